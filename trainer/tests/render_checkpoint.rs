//! `trainer render`: a checkpoint's greedy episode as a GIF. The rendered
//! episode is the evaluation's greedy episode; bad input exits 2.

use std::path::Path;
use std::process::Command;
use trainer::eval::{evaluate, EVAL_SEED_OFFSET};
use trainer::render::greedy_episode;
use world_server::MetricsSummary;

/// The trained N = 3 Target policy kept with the sources.
const TRAINED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/target-n3-trained.safetensors");

#[test]
fn the_rendered_episode_is_the_evaluations_greedy_episode() {
    let (spec, model) = trainer::ckpt::load_model(Path::new(TRAINED)).unwrap();
    let env = spec.env.with_paper_reward();
    for seed in [1u64, 7] {
        // `evaluate` runs world 0 of the run seed + EVAL_SEED_OFFSET for one episode.
        let ep = greedy_episode(&model, &env, seed + EVAL_SEED_OFFSET).unwrap();
        let rep = evaluate(&model, &env, 1, seed, 1).unwrap();
        assert_eq!(MetricsSummary::from_episodes(&[ep.metrics]), rep, "seed {seed}");
        assert_eq!(ep.frames.len(), env.episode_len + 1);
        for (k, f) in ep.frames.iter().enumerate() {
            assert_eq!(f.step, k);
            assert_eq!(f.agents.len(), 3);
        }
        assert_ne!(ep.frames[0].agents, ep.frames[env.episode_len].agents, "the agents move");
    }
}

fn trainer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
}

#[test]
fn the_binary_writes_one_frame_per_step_and_refuses_bad_input() {
    let dir = std::env::temp_dir().join(format!("trainer-render-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let gif_path = dir.join("ep.gif");
    let o = trainer()
        .args(["render", "--checkpoint", TRAINED, "--out", gif_path.to_str().unwrap(), "--size", "64"])
        .args(["--agents", "4", "--obstacles", "0..2"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stderr).contains("26 frames"));
    let mut dec = gif::DecodeOptions::new();
    dec.set_color_output(gif::ColorOutput::Indexed);
    let mut dec = dec.read_info(std::fs::File::open(&gif_path).unwrap()).unwrap();
    assert_eq!((dec.width(), dec.height()), (64, 64));
    let mut frames = 0;
    while let Some(f) = dec.read_next_frame().unwrap() {
        assert_eq!(f.buffer.len(), 64 * 64);
        frames += 1;
    }
    assert_eq!(frames, 26, "episode length 25 + the final state");

    let bogus = dir.join("bogus.safetensors");
    std::fs::write(&bogus, b"no").unwrap();
    for (args, names) in [
        (vec!["--checkpoint", bogus.to_str().unwrap()], "bogus.safetensors"),
        (vec!["--checkpoint", TRAINED, "--agents", "0"], "agents"),
        (vec!["--checkpoint", TRAINED, "--out", "/nonexistent-dir/ep.gif"], "--out"),
    ] {
        let o = trainer().arg("render").args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(names) && !err.contains("panicked"), "{args:?}: {err}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
