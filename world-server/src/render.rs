//! Drawing episodes as animated GIFs: agents, goal entities, obstacles,
//! landmarks, sensing radii and graph edges.
//!
//! A [`Frame`] is a plain snapshot (no borrow of the env), so any crate can
//! record frames while running its own policy and call [`write_gif`]:
//! ```no_run
//! # use world_server::{render::{Frame, RenderOptions, write_gif}, EnvConfig, VecEnv};
//! # use shm_types::GraphBatch;
//! let mut env = VecEnv::new(&EnvConfig::default(), 0, 0, 1).unwrap();
//! let mut graph = GraphBatch::default();
//! let mut frames = Vec::new();
//! let mut rewards = vec![0.0; env.agents()];
//! for _ in 0..25 {
//!     env.build_graph(&mut graph);
//!     frames.push(Frame::capture(&env, 0, Some(&graph)));
//!     env.step(&vec![1; env.agents()], &mut rewards);
//! }
//! write_gif("episode.gif".as_ref(), &frames, &RenderOptions::default()).unwrap();
//! ```

use crate::vec_env::VecEnv;
use shm_types::GraphBatch;
use std::borrow::Cow;
use std::path::Path;

/// One graph edge to draw, sender to receiver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    /// Sender position.
    pub from: [f32; 2],
    /// Receiver (agent) position.
    pub to: [f32; 2],
    /// Sender entity type (`shm_types::TYPE_*`).
    pub kind: u8,
}

/// A snapshot of one world to draw.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Frame {
    /// Agent positions `[N]`.
    pub agents: Vec<[f32; 2]>,
    /// Goal entity positions `[N]`.
    pub goals: Vec<[f32; 2]>,
    /// Goal entity assigned to each agent `[N]`.
    pub assignment: Vec<u32>,
    /// Obstacle positions `[M]`.
    pub obstacles: Vec<[f32; 2]>,
    /// Landmarks (Formation, Line).
    pub landmarks: Vec<[f32; 2]>,
    /// Graph edges `[E]` (empty: none drawn).
    pub edges: Vec<Edge>,
    /// Agent radius.
    pub agent_radius: f32,
    /// Goal and obstacle radius.
    pub entity_radius: f32,
    /// Sensing radius rho.
    pub sensing_radius: f32,
    /// Step within the episode (drawn as a progress bar).
    pub step: usize,
    /// Episode length.
    pub episode_len: usize,
}

impl Frame {
    /// Snapshot of world `w` of `env`; with `graph` (built from the same env
    /// state by `build_graph`) its edges for that world are included.
    pub fn capture(env: &VecEnv, w: usize, graph: Option<&GraphBatch>) -> Frame {
        let v = env.world(w);
        let n = env.agents();
        let pts = |xs: &[f32], ys: &[f32]| xs.iter().zip(ys).map(|(&x, &y)| [x, y]).collect::<Vec<_>>();
        let agents = pts(v.pos_x, v.pos_y);
        let mut edges = Vec::new();
        if let Some(g) = graph {
            if g.agents == n && g.worlds > w {
                for (i, &to) in agents.iter().enumerate() {
                    let r = w * n + i;
                    for e in g.offsets[r] as usize..g.offsets[r + 1] as usize {
                        let f = g.feat[e];
                        edges.push(Edge { from: [to[0] + f[2], to[1] + f[3]], to, kind: g.src_type[e] });
                    }
                }
            }
        }
        Frame {
            goals: pts(v.target_x, v.target_y),
            assignment: v.assignment.to_vec(),
            obstacles: pts(v.obstacle_x, v.obstacle_y),
            landmarks: v.landmarks.to_vec(),
            agents,
            edges,
            agent_radius: v.agent_radius,
            entity_radius: v.entity_radius,
            sensing_radius: v.sensing_radius,
            step: v.steps_done,
            episode_len: env.config().episode_len,
        }
    }
}

/// How to draw.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Image width and height in pixels.
    pub size: u16,
    /// Half width of the shown square in world units; `None` fits all frames.
    pub half_width: Option<f32>,
    /// Delay between frames in 1/100 s.
    pub delay_cs: u16,
    /// Draw each agent's sensing circle.
    pub show_sensing: bool,
    /// Draw graph edges.
    pub show_edges: bool,
    /// Draw a thin line from each agent to its assigned goal.
    pub show_assignment: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            size: 480,
            half_width: None,
            delay_cs: 10,
            show_sensing: true,
            show_edges: true,
            show_assignment: true,
        }
    }
}

/// Palette indices of the drawing.
pub mod colour {
    /// Background.
    pub const BACKGROUND: u8 = 0;
    /// Sensing circles.
    pub const SENSING: u8 = 1;
    /// Agent-agent edges.
    pub const EDGE_AGENT: u8 = 2;
    /// Goal-to-agent edges.
    pub const EDGE_GOAL: u8 = 3;
    /// Obstacle-to-agent edges.
    pub const EDGE_OBSTACLE: u8 = 4;
    /// Agents.
    pub const AGENT: u8 = 5;
    /// Goal entities.
    pub const GOAL: u8 = 6;
    /// Obstacles.
    pub const OBSTACLE: u8 = 7;
    /// Landmarks.
    pub const LANDMARK: u8 = 8;
    /// Agent-to-assigned-goal lines.
    pub const ASSIGNMENT: u8 = 9;
    /// Progress bar.
    pub const PROGRESS: u8 = 10;
}

/// RGB palette (16 entries) matching [`colour`].
pub const PALETTE: [[u8; 3]; 16] = [
    [250, 250, 250],
    [205, 210, 230],
    [90, 120, 220],
    [120, 200, 120],
    [220, 150, 150],
    [30, 60, 190],
    [20, 150, 50],
    [60, 60, 60],
    [0, 0, 0],
    [230, 210, 120],
    [140, 140, 140],
    [0, 0, 0],
    [0, 0, 0],
    [0, 0, 0],
    [0, 0, 0],
    [0, 0, 0],
];

/// An indexed-colour image.
struct Canvas {
    size: usize,
    px: Vec<u8>,
    scale: f32,
    half: f32,
}

impl Canvas {
    fn to_px(&self, p: [f32; 2]) -> (f32, f32) {
        ((p[0] + self.half) * self.scale, (self.half - p[1]) * self.scale)
    }

    fn put(&mut self, x: i64, y: i64, c: u8) {
        if x >= 0 && y >= 0 && (x as usize) < self.size && (y as usize) < self.size {
            self.px[y as usize * self.size + x as usize] = c;
        }
    }

    /// Disc (`ring = None`) or circle outline of the given pixel thickness.
    fn circle(&mut self, centre: [f32; 2], radius: f32, c: u8, ring: Option<f32>) {
        let (cx, cy) = self.to_px(centre);
        let r = (radius * self.scale).max(1.5);
        let (x0, x1) = ((cx - r - 1.0).floor() as i64, (cx + r + 1.0).ceil() as i64);
        let (y0, y1) = ((cy - r - 1.0).floor() as i64, (cy + r + 1.0).ceil() as i64);
        let s = self.size as i64;
        for y in y0.max(0)..=y1.min(s - 1) {
            for x in x0.max(0)..=x1.min(s - 1) {
                let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - cy).powi(2)).sqrt();
                let inside = match ring {
                    None => d <= r,
                    Some(t) => (d - r).abs() <= t * 0.5,
                };
                if inside {
                    self.put(x, y, c);
                }
            }
        }
    }

    fn line(&mut self, a: [f32; 2], b: [f32; 2], c: u8) {
        let ((x0, y0), (x1, y1)) = (self.to_px(a), self.to_px(b));
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().clamp(1.0, 4.0 * self.size as f32) as usize;
        for k in 0..=steps {
            let t = k as f32 / steps as f32;
            self.put((x0 + t * (x1 - x0)) as i64, (y0 + t * (y1 - y0)) as i64, c);
        }
    }
}

/// The half width that shows every entity of every frame, with a margin.
pub fn fit_half_width(frames: &[Frame]) -> f32 {
    let mut m = 1.0f32;
    for f in frames {
        for p in f.agents.iter().chain(&f.goals).chain(&f.obstacles).chain(&f.landmarks) {
            if p[0].is_finite() && p[1].is_finite() {
                m = m.max(p[0].abs()).max(p[1].abs());
            }
        }
    }
    m + 0.15
}

/// Draws one frame as `size * size` palette indices (row-major, top row first).
pub fn rasterize(frame: &Frame, opts: &RenderOptions, half_width: f32) -> Vec<u8> {
    let size = opts.size.max(16) as usize;
    let mut cv = Canvas {
        size,
        px: vec![colour::BACKGROUND; size * size],
        scale: size as f32 / (2.0 * half_width),
        half: half_width,
    };
    if opts.show_sensing {
        for &a in &frame.agents {
            cv.circle(a, frame.sensing_radius, colour::SENSING, Some(1.0));
        }
    }
    if opts.show_edges {
        for e in &frame.edges {
            let c = match e.kind {
                shm_types::TYPE_AGENT => colour::EDGE_AGENT,
                shm_types::TYPE_GOAL => colour::EDGE_GOAL,
                _ => colour::EDGE_OBSTACLE,
            };
            cv.line(e.from, e.to, c);
        }
    }
    if opts.show_assignment {
        for (i, &a) in frame.agents.iter().enumerate() {
            if let Some(&g) = frame.assignment.get(i).and_then(|&k| frame.goals.get(k as usize)) {
                cv.line(a, g, colour::ASSIGNMENT);
            }
        }
    }
    for &l in &frame.landmarks {
        cv.circle(l, 0.03, colour::LANDMARK, None);
    }
    for &g in &frame.goals {
        cv.circle(g, frame.entity_radius, colour::GOAL, Some(2.0));
    }
    for &o in &frame.obstacles {
        cv.circle(o, frame.entity_radius, colour::OBSTACLE, None);
    }
    for &a in &frame.agents {
        cv.circle(a, frame.agent_radius, colour::AGENT, None);
    }
    if let Some(w) = (size * frame.step.min(frame.episode_len)).checked_div(frame.episode_len) {
        for y in size - 4..size {
            for x in 0..w {
                cv.px[y * size + x] = colour::PROGRESS;
            }
        }
    }
    cv.px
}

/// Writes `frames` as a looping animated GIF.
pub fn write_gif(path: &Path, frames: &[Frame], opts: &RenderOptions) -> std::io::Result<()> {
    let half = opts.half_width.unwrap_or_else(|| fit_half_width(frames));
    let size = opts.size.max(16);
    let file = std::io::BufWriter::new(std::fs::File::create(path)?);
    let palette: Vec<u8> = PALETTE.iter().flatten().copied().collect();
    let mut enc = gif::Encoder::new(file, size, size, &palette).map_err(std::io::Error::other)?;
    enc.set_repeat(gif::Repeat::Infinite).map_err(std::io::Error::other)?;
    for f in frames {
        let px = rasterize(f, opts, half);
        let frame = gif::Frame {
            width: size,
            height: size,
            delay: opts.delay_cs,
            buffer: Cow::Owned(px),
            ..Default::default()
        };
        enc.write_frame(&frame).map_err(std::io::Error::other)?;
    }
    Ok(())
}
