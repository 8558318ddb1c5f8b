//! Environment configuration ([`EnvConfig`]), the task selector ([`Task`]),
//! and the error every bad input turns into ([`ConfigError`], naming the field).

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

/// Most agents per world an [`EnvConfig`] may ask for (keeps graph indices in
/// `u32`). Not the swarm's limit: `shm_types::payload` bounds the agents one
/// shared-memory payload carries.
pub const MAX_WORLD_AGENTS: usize = 100_000;
/// Most obstacles per world an [`EnvConfig`] may ask for.
pub const MAX_WORLD_OBSTACLES: usize = 100_000;

/// Which scenario the worlds run (docs/REFERENCE.md, paper section 4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Task {
    /// Each agent goes to its own goal (the paper's main task).
    #[default]
    Target,
    /// N agents, N goals, any agent may take any goal (per-step assignment).
    Coverage,
    /// Agents form a regular N-gon of radius 0.5 around one landmark.
    Formation,
    /// Agents spread evenly on the segment between two landmarks.
    Line,
}

impl Task {
    /// All tasks, in a fixed order.
    pub const ALL: [Task; 4] = [Task::Target, Task::Coverage, Task::Formation, Task::Line];

    /// The lowercase name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::Target => "target",
            Task::Coverage => "coverage",
            Task::Formation => "formation",
            Task::Line => "line",
        }
    }
}

impl fmt::Display for Task {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Task {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Task::ALL.into_iter().find(|t| t.name().eq_ignore_ascii_case(s)).ok_or_else(|| {
            ConfigError::new("task", format!("unknown task `{s}` (expected target, coverage, formation or line)"))
        })
    }
}

/// A refused input: which field, and why. `Display` prints `field: message`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    /// Path of the offending field, e.g. `sensing_radius` or `agents[2].pos`.
    pub field: String,
    /// What is wrong with it.
    pub message: String,
}

impl ConfigError {
    /// An error about `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError { field: field.into(), message: message.into() }
    }

    /// Converts a JSON parse error into a `ConfigError` naming the field at which it failed.
    pub fn from_json(err: serde_path_to_error::Error<serde_json::Error>) -> Self {
        let path = err.path().to_string();
        let inner = err.into_inner();
        // serde_json puts "missing field `x`" on the enclosing object: name x itself.
        let msg = inner.to_string();
        // serde_path_to_error writes "." for the root and "?" where it lost track.
        let root = path == "." || path == "?";
        let field = if let Some(rest) = msg.strip_prefix("missing field `") {
            let name = rest.split('`').next().unwrap_or("");
            if root {
                name.to_string()
            } else {
                format!("{path}.{name}")
            }
        } else if root {
            "(file)".to_string()
        } else {
            path
        };
        ConfigError::new(field, msg)
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// Parses JSON text into `T`, naming the failing field on error.
pub fn parse_json<T: for<'de> Deserialize<'de>>(text: &str) -> Result<T, ConfigError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    serde_path_to_error::deserialize(de).map_err(ConfigError::from_json)
}

/// Reads a file into a string, as a `ConfigError` naming the file on failure.
pub fn read_text(path: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(path)
        .map_err(|e| ConfigError::new("(file)", format!("cannot read {}: {e}", path.display())))
}

/// Everything that defines a run's worlds. Every field is required in a config
/// file (unknown fields are refused); `Default` is the paper's Target task with
/// N = 3 agents and 3 obstacles.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// The scenario (`target`, `coverage`, `formation`, `line`).
    pub task: Task,
    /// Number of agents N (>= 1); also the number of goals / formation slots.
    pub agents: usize,
    /// Fewest obstacles in an episode. The count is drawn per episode
    /// uniformly in `obstacles_min..=obstacles_max` (paper default 3..=3,
    /// transfer test 0..=10).
    pub obstacles_min: usize,
    /// Most obstacles in an episode (>= `obstacles_min`).
    pub obstacles_max: usize,
    /// Sensing radius rho of the agent-entity graph (paper 1.0); > 0.
    pub sensing_radius: f32,
    /// Steps per episode (paper 25); a time limit, the caller resets.
    pub episode_len: usize,
    /// Neighbourhood observation mode: entities closer than this are seen
    /// (authors' `max_edge_dist`, 1.0); > 0.
    pub nbd_dist: f32,
    /// Neighbourhood observation mode: at most this many entities, zero padded
    /// (authors' `num_nbd_entities`, 3).
    pub max_nbd_entities: usize,
    /// Scale of every spawn box (1.0 = the authors' environment). Larger values
    /// spread entities out, e.g. `sqrt(N / 3)` keeps the paper's N = 3 density.
    pub spawn_scale: f32,
    /// Training worlds of several densities: when not empty, world `w` of a batch spawns
    /// its episodes at scale `spawn_scale_mix[w % len]` instead of `spawn_scale` (e.g.
    /// `[1, 1, 0.6]`: a third of the worlds three times as dense). Evaluations use
    /// `spawn_scale` alone ([`EnvConfig::with_paper_reward`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub spawn_scale_mix: Vec<f32>,
    /// Penalty per collision event (each agent-agent overlap, and an agent on an
    /// obstacle) in the tasks whose reward has one; `None`: the task's own (Target 5,
    /// the authors'; Coverage 1). A training run may raise it; evaluations report the
    /// task's reward ([`EnvConfig::with_paper_reward`]).
    #[serde(default)]
    pub collision_penalty: Option<f32>,
    /// Training shaping: the penalty for touching (or nearly touching) an obstacle, where
    /// it should differ from [`EnvConfig::collision_penalty`] (`None`: the same). Evaluations
    /// use the task's own ([`EnvConfig::with_paper_reward`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obstacle_penalty: Option<f32>,
    /// Training shaping: the collision penalty also applies to near misses, pairs
    /// closer than the contact distance plus this margin (0 = contact only, the
    /// paper; at most [`MAX_COLLISION_MARGIN`]). #col always counts contacts only;
    /// evaluations use 0 ([`EnvConfig::with_paper_reward`]).
    #[serde(default)]
    pub collision_margin: f32,
    /// How the penalty falls off across the margin: [`MarginShape::Step`] (the whole
    /// penalty up to the contact distance plus the margin) or [`MarginShape::Linear`]
    /// (the whole penalty at contact, falling linearly to 0 at the margin's edge).
    /// Contacts always cost the whole penalty; without a margin the two are the same.
    #[serde(default)]
    pub margin_shape: MarginShape,
    /// Training shaping: an agent within 0.05 of its goal pays the obstacle part of
    /// the penalty for contact only, not for a near miss inside the margin (a goal may
    /// lie 0.1 from an obstacle, where the whole margin covers it). Agent-agent near
    /// misses still count. No effect without a margin.
    #[serde(default, skip_serializing_if = "is_false")]
    pub margin_waived_at_goal: bool,
    /// Training shaping: an agent closer than this to its goal pays the agent-agent
    /// penalty for contact only, not for a near miss inside the margin (0: off; at most
    /// [`MAX_AGENT_MARGIN_WAIVER`]), so a neighbour parked beside its goal does not charge
    /// its final approach. The neighbour still pays its own near miss unless it too is
    /// that close to its goal. No effect without a margin.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub agent_margin_waiver: f32,
    /// Training shaping: each agent's collision penalties (contacts and near misses,
    /// agent-agent and obstacle) go to that agent alone instead of into the shared team
    /// reward, so a policy-gradient step credits the agent that collided. The rest of
    /// the reward (the goal terms) stays shared. The world then reports the penalties
    /// apart ([`crate::VecEnv::own_penalties`]); evaluations share them as the paper
    /// does ([`EnvConfig::with_paper_reward`]).
    #[serde(default, skip_serializing_if = "is_false")]
    pub penalties_own: bool,
}

/// How a near miss inside [`EnvConfig::collision_margin`] is penalised.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MarginShape {
    /// The whole collision penalty anywhere inside the margin.
    #[default]
    Step,
    /// The penalty times `(contact + margin - d) / margin` at distance `d` inside the
    /// margin: 1 at contact, 0 at the margin's edge.
    Linear,
}

impl MarginShape {
    /// Every shape, in the order the tools list them.
    pub const ALL: [MarginShape; 2] = [MarginShape::Step, MarginShape::Linear];

    /// The shape's name in commands and config files (`step`, `linear`).
    pub fn name(self) -> &'static str {
        match self {
            MarginShape::Step => "step",
            MarginShape::Linear => "linear",
        }
    }

    /// The share of the collision penalty a pair at distance `d` pays, with contact
    /// distance `dmin` and margin `margin`.
    #[inline]
    pub fn weight(self, d: f32, dmin: f32, margin: f32) -> f32 {
        if d < dmin {
            1.0
        } else if d < dmin + margin {
            match self {
                MarginShape::Step => 1.0,
                MarginShape::Linear => (dmin + margin - d) / margin,
            }
        } else {
            0.0
        }
    }
}

/// Largest [`EnvConfig::collision_margin`]: the contact pass visits pairs up to
/// the contact distance plus this (where the soft contact force vanishes).
pub const MAX_COLLISION_MARGIN: f32 = 0.04;

/// The largest [`EnvConfig::agent_margin_waiver`]: the whole spawn box's diagonal would
/// waive every near miss; 0.5 is five contact distances.
pub const MAX_AGENT_MARGIN_WAIVER: f32 = 0.5;

impl Default for EnvConfig {
    fn default() -> Self {
        EnvConfig {
            task: Task::Target,
            agents: 3,
            obstacles_min: 3,
            obstacles_max: 3,
            sensing_radius: shm_types::DEFAULT_SENSING_RADIUS,
            episode_len: shm_types::DEFAULT_EPISODE_LEN,
            nbd_dist: 1.0,
            max_nbd_entities: 3,
            spawn_scale: 1.0,
            spawn_scale_mix: Vec::new(),
            collision_penalty: None,
            obstacle_penalty: None,
            collision_margin: 0.0,
            margin_shape: MarginShape::Step,
            margin_waived_at_goal: false,
            agent_margin_waiver: 0.0,
            penalties_own: false,
        }
    }
}

/// A spawn scale (`spawn_scale`, or one of `spawn_scale_mix`): finite, > 0, at most 1e4.
fn spawn_scale_in_range(field: &str, v: f32) -> Result<(), ConfigError> {
    positive_finite(field, v)?;
    if v > 1.0e4 {
        return Err(ConfigError::new(field, format!("at most 1e4, got {v}")));
    }
    Ok(())
}

/// A penalty, where set: a finite number >= 0.
fn non_negative_penalty(field: &str, p: Option<f32>) -> Result<(), ConfigError> {
    match p {
        Some(p) if !p.is_finite() || p < 0.0 => {
            Err(ConfigError::new(field, format!("must be a finite number >= 0, got {p}")))
        }
        _ => Ok(()),
    }
}

/// Serde: leave a switched-off training shaping out of saved configs (they stay readable by
/// builds that predate it).
fn is_false(b: &bool) -> bool {
    !*b
}

/// Serde: as [`is_false`], for a shaping switched off by 0.
fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

fn positive_finite(field: &str, v: f32) -> Result<(), ConfigError> {
    if !v.is_finite() {
        return Err(ConfigError::new(field, format!("must be a finite number, got {v}")));
    }
    if v <= 0.0 {
        return Err(ConfigError::new(field, format!("must be > 0, got {v}")));
    }
    Ok(())
}

impl EnvConfig {
    /// The paper's configuration for `task` with `agents` agents and `obstacles` obstacles.
    pub fn new(task: Task, agents: usize, obstacles: usize) -> Self {
        EnvConfig { task, agents, obstacles_min: obstacles, obstacles_max: obstacles, ..Default::default() }
    }

    /// The same worlds with the task's own reward (its collision penalty, no margin) and
    /// without the training-only spawn mix: what evaluations run.
    pub fn with_paper_reward(&self) -> EnvConfig {
        EnvConfig {
            collision_penalty: None,
            obstacle_penalty: None,
            collision_margin: 0.0,
            margin_shape: MarginShape::Step,
            margin_waived_at_goal: false,
            agent_margin_waiver: 0.0,
            penalties_own: false,
            spawn_scale_mix: Vec::new(),
            ..self.clone()
        }
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(0.0..=MAX_COLLISION_MARGIN).contains(&self.collision_margin) {
            return Err(ConfigError::new(
                "collision_margin",
                format!("must lie in [0, {MAX_COLLISION_MARGIN}], got {}", self.collision_margin),
            ));
        }
        if !(0.0..=MAX_AGENT_MARGIN_WAIVER).contains(&self.agent_margin_waiver) {
            return Err(ConfigError::new(
                "agent_margin_waiver",
                format!("must lie in [0, {MAX_AGENT_MARGIN_WAIVER}], got {}", self.agent_margin_waiver),
            ));
        }
        non_negative_penalty("obstacle_penalty", self.obstacle_penalty)?;
        non_negative_penalty("collision_penalty", self.collision_penalty)?;
        if self.agents == 0 {
            return Err(ConfigError::new("agents", "must be at least 1, got 0"));
        }
        if self.agents > MAX_WORLD_AGENTS {
            return Err(ConfigError::new("agents", format!("at most {MAX_WORLD_AGENTS}, got {}", self.agents)));
        }
        if self.obstacles_max > MAX_WORLD_OBSTACLES {
            return Err(ConfigError::new(
                "obstacles_max",
                format!("at most {MAX_WORLD_OBSTACLES}, got {}", self.obstacles_max),
            ));
        }
        if self.obstacles_min > self.obstacles_max {
            return Err(ConfigError::new(
                "obstacles_min",
                format!("must be <= obstacles_max ({}), got {}", self.obstacles_max, self.obstacles_min),
            ));
        }
        positive_finite("sensing_radius", self.sensing_radius)?;
        if self.episode_len == 0 {
            return Err(ConfigError::new("episode_len", "must be at least 1, got 0"));
        }
        if self.episode_len > u32::MAX as usize {
            return Err(ConfigError::new("episode_len", "too large"));
        }
        positive_finite("nbd_dist", self.nbd_dist)?;
        spawn_scale_in_range("spawn_scale", self.spawn_scale)?;
        for &v in &self.spawn_scale_mix {
            spawn_scale_in_range("spawn_scale_mix", v)?;
        }
        if self.penalties_own && self.task.scenario().collision_penalty() == 0.0 {
            return Err(ConfigError::new(
                "penalties_own",
                format!("the {} task's reward has no collision penalty to credit", self.task.name()),
            ));
        }
        Ok(())
    }

    /// The spawn scale of world `w`'s episodes: `spawn_scale_mix[w % len]`, else `spawn_scale`.
    pub fn spawn_scale_of(&self, w: usize) -> f32 {
        if self.spawn_scale_mix.is_empty() {
            self.spawn_scale
        } else {
            self.spawn_scale_mix[w % self.spawn_scale_mix.len()]
        }
    }

    /// Parses and validates a JSON config.
    pub fn from_json_str(text: &str) -> Result<Self, ConfigError> {
        let cfg: EnvConfig = parse_json(text)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a JSON config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        Self::from_json_str(&read_text(path)?)
    }
}

/// Parses `--obstacles`: `M` or an inclusive range `A..B` (also written `A..=B`; the count is drawn
/// per episode and world). Returns `(min, max)`.
pub fn parse_obstacles(s: &str) -> Result<(usize, usize), ConfigError> {
    let bad = || ConfigError::new("obstacles", format!("expected a count M or a range A..B, got {s:?}"));
    let (a, b) = match s.split_once("..") {
        Some((a, b)) => {
            (a.trim().parse().map_err(|_| bad())?, b.trim_start_matches('=').trim().parse().map_err(|_| bad())?)
        }
        None => {
            let m = s.trim().parse().map_err(|_| bad())?;
            (m, m)
        }
    };
    if a > b {
        return Err(ConfigError::new("obstacles", format!("range {a}..{b} is empty")));
    }
    Ok((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json_with(field: &str, value: &str) -> String {
        let mut v = serde_json::to_value(EnvConfig::default()).unwrap();
        v[field] = serde_json::from_str(value).unwrap();
        v.to_string()
    }

    #[test]
    fn default_round_trips_and_validates() {
        let cfg = EnvConfig::default();
        cfg.validate().unwrap();
        let text = serde_json::to_string(&cfg).unwrap();
        assert_eq!(EnvConfig::from_json_str(&text).unwrap(), cfg);
        assert!(text.contains("\"task\":\"target\""));
    }

    #[test]
    fn task_parses_case_insensitively() {
        assert_eq!("Formation".parse::<Task>().unwrap(), Task::Formation);
        let e = "circle".parse::<Task>().unwrap_err();
        assert_eq!(e.field, "task");
    }

    #[test]
    fn missing_field_is_named() {
        let mut v = serde_json::to_value(EnvConfig::default()).unwrap();
        v.as_object_mut().unwrap().remove("sensing_radius");
        let e = EnvConfig::from_json_str(&v.to_string()).unwrap_err();
        assert_eq!(e.field, "sensing_radius", "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = EnvConfig::from_json_str(&json_with("agents", "\"three\"")).unwrap_err();
        assert_eq!(e.field, "agents", "{e}");
        let e = EnvConfig::from_json_str(&json_with("task", "\"circle\"")).unwrap_err();
        assert_eq!(e.field, "task", "{e}");
    }

    #[test]
    fn bad_values_are_named() {
        for (field, value) in [
            ("agents", "0"),
            ("agents", "100001"), // MAX_WORLD_AGENTS + 1
            ("obstacles_max", "100001"),
            ("sensing_radius", "-1.0"),
            ("sensing_radius", "1e39"), // overflows f32 to infinity
            ("nbd_dist", "0"),
            ("episode_len", "0"),
            ("spawn_scale", "-2"),
            ("obstacles_min", "7"),
        ] {
            let e = EnvConfig::from_json_str(&json_with(field, value)).unwrap_err();
            assert_eq!(e.field, field, "{field}={value}: {e}");
            assert!(e.to_string().starts_with(field));
        }
    }

    #[test]
    fn unknown_field_and_syntax_errors_are_refused() {
        let e = EnvConfig::from_json_str(&json_with("agnets", "3")).unwrap_err();
        assert!(e.message.contains("agnets"), "{e}");
        assert!(EnvConfig::from_json_str("{\"task\": ").is_err());
    }

    #[test]
    fn obstacle_counts_and_ranges_parse() {
        assert_eq!(parse_obstacles("3").unwrap(), (3, 3));
        assert_eq!(parse_obstacles("0..10").unwrap(), (0, 10));
        for bad in ["", "x", "3..", "5..2", "-1"] {
            assert_eq!(parse_obstacles(bad).unwrap_err().field, "obstacles", "{bad}");
        }
    }
}
