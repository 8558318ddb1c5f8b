//! Rendering: frames from a running env become a looping GIF with every
//! kind of entity and edge drawn.

use shm_types::GraphBatch;
use world_server::render::{colour, rasterize, write_gif, Frame, RenderOptions};
use world_server::{EnvConfig, Task, VecEnv};

fn frames(task: Task, steps: usize) -> Vec<Frame> {
    let mut env = VecEnv::new(&EnvConfig::new(task, 4, 3), 11, 0, 2).unwrap();
    let mut graph = GraphBatch::default();
    let mut rewards = vec![0.0; 8];
    let mut out = Vec::new();
    for t in 0..steps {
        env.build_graph(&mut graph);
        out.push(Frame::capture(&env, 1, Some(&graph)));
        let actions: Vec<u8> = (0..8).map(|r| ((r + t) % 5) as u8).collect();
        env.step(&actions, &mut rewards);
    }
    out
}

#[test]
fn capture_takes_the_worlds_edges() {
    let mut env = VecEnv::new(&EnvConfig::default(), 2, 0, 3).unwrap();
    let mut graph = GraphBatch::default();
    env.build_graph(&mut graph);
    let f = Frame::capture(&env, 2, Some(&graph));
    let n = env.agents();
    assert_eq!(f.edges.len(), (graph.offsets[3 * n] - graph.offsets[2 * n]) as usize);
    for e in &f.edges {
        assert!(f.agents.contains(&e.to));
        let d = (e.from[0] - e.to[0]).hypot(e.from[1] - e.to[1]);
        assert!(d < f.sensing_radius);
    }
    assert_eq!(f.obstacles.len(), 3);
}

#[test]
fn raster_shows_every_kind_of_thing() {
    let fs = frames(Task::Target, 2);
    let px = rasterize(&fs[0], &RenderOptions::default(), 1.2);
    assert_eq!(px.len(), 480 * 480);
    for c in [colour::BACKGROUND, colour::SENSING, colour::AGENT, colour::GOAL, colour::OBSTACLE, colour::ASSIGNMENT] {
        assert!(px.contains(&c), "colour {c} missing");
    }
    assert!(fs[0].edges.iter().any(|e| e.kind == shm_types::TYPE_GOAL));
    let no_extras =
        RenderOptions { show_sensing: false, show_edges: false, show_assignment: false, ..Default::default() };
    let px = rasterize(&fs[0], &no_extras, 1.2);
    for c in [colour::SENSING, colour::EDGE_AGENT, colour::EDGE_GOAL, colour::EDGE_OBSTACLE, colour::ASSIGNMENT] {
        assert!(!px.contains(&c), "colour {c} drawn although disabled");
    }
}

#[test]
fn gif_has_one_frame_per_snapshot() {
    let dir = std::env::temp_dir().join(format!("world-server-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for task in Task::ALL {
        let fs = frames(task, 6);
        let path = dir.join(format!("{task}.gif"));
        let opts = RenderOptions { size: 160, ..Default::default() };
        write_gif(&path, &fs, &opts).unwrap();
        let mut dec = gif::DecodeOptions::new();
        dec.set_color_output(gif::ColorOutput::Indexed);
        let mut dec = dec.read_info(std::fs::File::open(&path).unwrap()).unwrap();
        assert_eq!((dec.width(), dec.height()), (160, 160));
        let mut count = 0;
        while let Some(frame) = dec.read_next_frame().unwrap() {
            assert_eq!(frame.buffer.len(), 160 * 160);
            assert!(frame.buffer.contains(&colour::AGENT));
            count += 1;
        }
        assert_eq!(count, 6, "{task}");
    }
    // The binary renders too.
    let out = dir.join("cli.gif");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_world-server"))
        .args(["render", "--task", "line", "--agents", "5", "--size", "120", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    assert!(std::fs::metadata(&out).unwrap().len() > 1000);
}
