//! K worlds as the Python `VecEnv` runs them.
//!
//! A thin layer over [`world_server::VecEnv`] that adds what a Python
//! vector environment needs and the Rust one leaves to its caller:
//! - reset semantics: the first [`Worlds::reset`] starts episode 0 of every
//!   world, later ones each world's next episode; a seed restarts the run at
//!   episode 0 of that seed; an explicit episode number starts exactly that
//!   episode (episode `e` of world `w` depends only on (seed, w, e));
//! - the time limit: a world whose episode reached `episode_len` steps is
//!   truncated; with auto-reset it starts its next episode within the same
//!   step (its metrics are reported), without it the next step is refused
//!   until [`Worlds::reset`];
//! - actions checked before they reach the world (shape and range), so that
//!   bad input is an error, never a panic.

use crate::entity::EntityGraph;
use shm_types::{GraphBatch, NUM_ACTIONS};
use world_server::shield::{shielded_actions, ShieldConfig, ShieldMemory, ShieldScratch};
use world_server::{EnvConfig, EpisodeMetrics, ObsMode, VecEnv};

/// Parses an observation-mode name ([`ObsMode::name`]: `local`, `global`,
/// `global-no-goals`, `nbd`; also `neighbourhood`, `neighborhood`), case-insensitive.
pub fn parse_obs_mode(s: &str) -> Result<ObsMode, String> {
    let lower = s.to_ascii_lowercase();
    let name = match lower.as_str() {
        "neighbourhood" | "neighborhood" => "nbd",
        other => other,
    };
    ObsMode::ALL.into_iter().find(|m| m.name() == name).ok_or_else(|| {
        let known: Vec<&str> = ObsMode::ALL.iter().map(|m| m.name()).collect();
        format!("obs_mode: unknown observation mode `{s}` (expected one of {})", known.join(", "))
    })
}

/// Everything that defines a [`Worlds`].
#[derive(Clone, Debug, PartialEq)]
pub struct WorldsSpec {
    /// The worlds' configuration (task, N, obstacles, radii, episode length).
    pub cfg: EnvConfig,
    /// Number of worlds K.
    pub worlds: usize,
    /// Global index of local world 0 (world `w` of a run is the same whatever K).
    pub first_world: usize,
    /// Run seed.
    pub seed: u64,
    /// Which observation [`Worlds::observe`] writes.
    pub obs_mode: ObsMode,
    /// Start a truncated world's next episode within the same step.
    pub autoreset: bool,
}

/// One episode that ended in a step: local world index and its metrics.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ended {
    /// Local world index.
    pub world: usize,
    /// Episode number (of that world) that ended.
    pub episode: u64,
    /// The paper's metrics of that episode.
    pub metrics: EpisodeMetrics,
}

/// K worlds with reset, time-limit and action checking (module docs).
#[derive(Clone, Debug)]
pub struct Worlds {
    spec: WorldsSpec,
    env: VecEnv,
    /// `reset` was called at least once (stepping needs it).
    started: bool,
    /// Scratch graph of [`Worlds::entity_graph`].
    scratch: GraphBatch,
    /// The contact shield's memory of each agent's episode `[K * N]` ([`Worlds::shield`]).
    shield_memory: Vec<ShieldMemory>,
    /// The contact shield's buffers.
    shield_scratch: ShieldScratch,
}

impl Worlds {
    /// Builds the worlds (not yet reset); the error names the bad field.
    pub fn new(spec: WorldsSpec) -> Result<Self, String> {
        let env = VecEnv::new(&spec.cfg, spec.seed, spec.first_world, spec.worlds).map_err(|e| e.to_string())?;
        Ok(Worlds {
            spec,
            env,
            started: false,
            scratch: GraphBatch::default(),
            shield_memory: Vec::new(),
            shield_scratch: ShieldScratch::default(),
        })
    }

    /// The specification (with the seed of the last seeded reset).
    pub fn spec(&self) -> &WorldsSpec {
        &self.spec
    }
    /// The underlying worlds.
    pub fn env(&self) -> &VecEnv {
        &self.env
    }
    /// Number of worlds K.
    pub fn worlds(&self) -> usize {
        self.spec.worlds
    }
    /// Agents per world N.
    pub fn agents(&self) -> usize {
        self.spec.cfg.agents
    }
    /// Width of one agent's observation in the configured mode.
    pub fn obs_dim(&self) -> usize {
        self.env.obs_dim(self.spec.obs_mode)
    }
    /// Width of one agent's observation in `mode`.
    pub fn obs_dim_of(&self, mode: ObsMode) -> usize {
        self.env.obs_dim(mode)
    }
    /// Whether [`Worlds::reset`] has been called.
    pub fn started(&self) -> bool {
        self.started
    }

    /// Starts new episodes in every world. `seed`: restart the run with this
    /// seed (episode 0); otherwise the first reset starts episode 0 and later
    /// ones each world's next episode. `episode`: start exactly this episode
    /// number in every world instead.
    pub fn reset(&mut self, seed: Option<u64>, episode: Option<u64>) -> Result<(), String> {
        if let Some(s) = seed {
            self.spec.seed = s;
            self.env =
                VecEnv::new(&self.spec.cfg, s, self.spec.first_world, self.spec.worlds).map_err(|e| e.to_string())?;
        }
        match episode {
            Some(e) => (0..self.spec.worlds).for_each(|w| self.env.start_episode_number(w, e)),
            // `new` (and a seeded rebuild) already started episode 0, unstepped.
            None if seed.is_some() || !self.started => {}
            None => self.env.reset_all(),
        }
        self.started = true;
        Ok(())
    }

    /// The contact shield's actions `out` `[K * N]` in the current state, from the
    /// agents' logits `[K * N * 5]` (Target only) with the settings `cfg`: what
    /// `trainer eval --shield` takes, each agent predicting the agents it senses
    /// under their greedy actions and remembering its episode here
    /// (`world_server::shield::shielded_actions`). The error names what to fix.
    pub fn shield(&mut self, cfg: &ShieldConfig, logits: &[f32], out: &mut [u8]) -> Result<(), String> {
        cfg.validate_for(&self.spec.cfg)?;
        if !self.started {
            return Err("shield: call reset() before the first step".into());
        }
        let (k, n) = (self.worlds(), self.agents());
        if logits.len() != k * n * NUM_ACTIONS || out.len() != k * n {
            return Err(format!(
                "logits: expected {} values ({k}, {n}, {NUM_ACTIONS}), got {}",
                k * n * NUM_ACTIONS,
                logits.len()
            ));
        }
        if let Some(r) = logits.iter().position(|l| !l.is_finite()) {
            let (w, i) = (r / NUM_ACTIONS / n, r / NUM_ACTIONS % n);
            return Err(format!("logits: not finite at world {w}, agent {i} ({})", logits[r]));
        }
        self.shield_memory.resize(k * n, ShieldMemory::default());
        shielded_actions(cfg, &self.env, logits, &mut self.shield_memory, &mut self.shield_scratch, out);
        Ok(())
    }

    /// Advances every world one step. `actions`: `[K * N]` in `0..5` (checked
    /// by the caller, see [`check_actions`]); `rewards`: `[K * N]` each agent's
    /// (shared team) reward; `truncated`: `[K]` the episode hit its time limit
    /// in this step. Ended episodes are appended to `ended` (after auto-reset
    /// the world already runs its next episode).
    pub fn step(
        &mut self,
        actions: &[u8],
        rewards: &mut [f32],
        truncated: &mut [bool],
        ended: &mut Vec<Ended>,
    ) -> Result<(), String> {
        let (k, n, len) = (self.spec.worlds, self.agents(), self.spec.cfg.episode_len);
        if !self.started {
            return Err("step() before reset(): call reset() first".into());
        }
        if actions.len() != k * n || rewards.len() != k * n || truncated.len() != k {
            return Err(format!(
                "step: buffers of {} actions / {} rewards / {} flags, expected {} / {} / {k}",
                actions.len(),
                rewards.len(),
                truncated.len(),
                k * n,
                k * n
            ));
        }
        if let Some(w) = (0..k).find(|&w| self.env.steps_done(w) >= len) {
            return Err(format!(
                "world {w}'s episode is over (it ran episode_len = {len} steps): call reset() first \
                 (or create the env with autoreset=True)"
            ));
        }
        if let Some(r) = actions.iter().position(|&a| a as usize >= NUM_ACTIONS) {
            return Err(action_range_message(r / n, r % n, actions[r] as i128));
        }
        self.env.step(actions, rewards);
        for (w, t) in truncated.iter_mut().enumerate() {
            *t = self.env.steps_done(w) >= len;
            if *t {
                ended.push(Ended { world: w, episode: self.env.episode(w), metrics: self.env.episode_metrics(w) });
                if self.spec.autoreset {
                    self.env.reset_world(w);
                }
            }
        }
        Ok(())
    }

    /// Writes every agent's observation in the configured mode, `[K * N * obs_dim]`.
    pub fn observe(&self, out: &mut [f32]) {
        self.env.obs(self.spec.obs_mode, out);
    }

    /// Writes every agent's observation in `mode`, `[K * N * obs_dim_of(mode)]`.
    pub fn observe_mode(&self, mode: ObsMode, out: &mut [f32]) {
        self.env.obs(mode, out);
    }

    /// Builds the agent-entity graph of every world (the network's input, CSR over agents).
    pub fn build_graph(&mut self, out: &mut GraphBatch) {
        self.env.build_graph(out);
    }

    /// Builds the graph with one node per entity (see [`crate::entity`]).
    pub fn entity_graph(&mut self, out: &mut EntityGraph) -> Result<(), String> {
        self.env.build_graph(&mut self.scratch);
        crate::entity::from_graph(&self.env, &self.scratch, out)
    }

    /// Metrics of world `w`'s current episode so far.
    pub fn metrics(&self, w: usize) -> EpisodeMetrics {
        self.env.episode_metrics(w)
    }
}

/// The message for an action outside `0..5` at world `w`, agent `i`.
pub fn action_range_message(w: usize, i: usize, a: i128) -> String {
    format!(
        "actions[{w}, {i}] = {a} is not an action: expected an integer in 0..=4 \
         (0 no-op, 1 +x, 2 -x, 3 +y, 4 -y)"
    )
}

/// Checks that `shape` is `(K, N)` or `(K * N,)`; the message names both.
pub fn check_action_shape(shape: &[usize], k: usize, n: usize) -> Result<(), String> {
    if shape == [k, n] || shape == [k * n] {
        Ok(())
    } else {
        Err(format!("actions: expected shape ({k}, {n}) (worlds, agents) or ({},), got {}", k * n, shape_str(shape)))
    }
}

/// A shape as Python prints it: `(4, 3)`, `(12,)`, `()`.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// Converts integer actions (row-major `[K * N]`) into `out`, refusing any
/// value outside `0..5` with a message naming the world and the agent.
pub fn check_actions<T: Copy + Into<i128>>(
    values: impl IntoIterator<Item = T>,
    n: usize,
    out: &mut [u8],
) -> Result<(), String> {
    let mut count = 0;
    for (r, v) in values.into_iter().enumerate() {
        let a: i128 = v.into();
        if !(0..NUM_ACTIONS as i128).contains(&a) {
            return Err(action_range_message(r / n, r % n, a));
        }
        if r < out.len() {
            out[r] = a as u8;
        }
        count += 1;
    }
    if count != out.len() {
        return Err(format!("actions: {count} values, expected {}", out.len()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_server::Task;

    fn spec(task: Task, k: usize, autoreset: bool) -> WorldsSpec {
        WorldsSpec {
            cfg: EnvConfig::new(task, 3, 3),
            worlds: k,
            first_world: 0,
            seed: 7,
            obs_mode: ObsMode::Local,
            autoreset,
        }
    }

    fn obs(w: &Worlds) -> Vec<f32> {
        let mut o = vec![0.0; w.worlds() * w.agents() * w.obs_dim()];
        w.observe(&mut o);
        o
    }

    #[test]
    fn step_before_reset_and_bad_actions_are_errors() {
        let mut w = Worlds::new(spec(Task::Target, 2, true)).unwrap();
        let (mut r, mut t, mut e) = (vec![0.0; 6], vec![false; 2], vec![]);
        let err = w.step(&[0; 6], &mut r, &mut t, &mut e).unwrap_err();
        assert!(err.contains("reset"), "{err}");
        w.reset(None, None).unwrap();
        let err = w.step(&[0, 0, 0, 0, 5, 0], &mut r, &mut t, &mut e).unwrap_err();
        assert!(err.contains("actions[1, 1] = 5"), "{err}");
        let err = w.step(&[0; 5], &mut r, &mut t, &mut e).unwrap_err();
        assert!(err.contains("expected 6"), "{err}");
        let mut out = [0u8; 4];
        assert!(check_actions([0i64, 1, 2, -1], 2, &mut out).unwrap_err().contains("actions[1, 1] = -1"));
        assert!(check_actions([0i64, 1, 2], 2, &mut out).unwrap_err().contains("3 values"));
        check_actions([4u8, 3, 2, 1], 2, &mut out).unwrap();
        assert_eq!(out, [4, 3, 2, 1]);
        assert!(check_action_shape(&[2, 3], 2, 3).is_ok() && check_action_shape(&[6], 2, 3).is_ok());
        assert!(check_action_shape(&[3, 2], 2, 3).unwrap_err().contains("(2, 3)"));
    }

    #[test]
    fn unknown_names_and_bad_configs_are_named() {
        assert!(parse_obs_mode("NBD").is_ok());
        assert!(parse_obs_mode("graphs").unwrap_err().starts_with("obs_mode"));
        let mut s = spec(Task::Target, 1, true);
        s.cfg.agents = 0;
        assert!(Worlds::new(s).unwrap_err().starts_with("agents"));
        let mut s = spec(Task::Target, 0, true);
        s.worlds = 0;
        assert!(Worlds::new(s).unwrap_err().starts_with("worlds"));
    }

    #[test]
    fn reset_semantics_follow_the_episode_numbers() {
        let mut a = Worlds::new(spec(Task::Coverage, 3, true)).unwrap();
        a.reset(None, None).unwrap();
        assert!((0..3).all(|w| a.env().episode(w) == 0));
        let first = obs(&a);
        a.reset(None, None).unwrap();
        assert!((0..3).all(|w| a.env().episode(w) == 1));
        let second = obs(&a);
        assert_ne!(first, second);
        // Seeded reset: episode 0 of the same seed is the same state.
        a.reset(Some(7), None).unwrap();
        assert_eq!(obs(&a), first);
        // An explicit episode number is that episode, whatever came before.
        a.reset(None, Some(1)).unwrap();
        assert_eq!(obs(&a), second);
        // A world is the same world whatever K and first_world.
        let mut one = Worlds::new(WorldsSpec { worlds: 1, first_world: 2, ..spec(Task::Coverage, 1, true) }).unwrap();
        one.reset(None, Some(1)).unwrap();
        assert_eq!(obs(&one), second[2 * 3 * 6..].to_vec());
    }

    #[test]
    fn time_limit_truncates_and_autoreset_reports_metrics() {
        for autoreset in [true, false] {
            let mut w = Worlds::new(spec(Task::Target, 2, autoreset)).unwrap();
            w.reset(None, None).unwrap();
            let (mut r, mut t, mut e) = (vec![0.0; 6], vec![false; 2], vec![]);
            let mut ret = [0.0f32; 2];
            for step in 1..=25 {
                let want = w.metrics(0);
                w.step(&[1, 2, 3, 4, 0, 1], &mut r, &mut t, &mut e).unwrap();
                ret[0] += r[0];
                ret[1] += r[3];
                assert_eq!(t, vec![step == 25; 2], "step {step}");
                assert!(want.reward.is_finite());
            }
            assert_eq!(e.len(), 2);
            assert_eq!((e[0].world, e[0].episode, e[1].world), (0, 0, 1));
            assert!((e[0].metrics.reward - ret[0]).abs() < 1e-3 && (e[1].metrics.reward - ret[1]).abs() < 1e-3);
            if autoreset {
                assert_eq!((w.env().episode(0), w.env().steps_done(0)), (1, 0));
                w.step(&[0; 6], &mut r, &mut t, &mut e).unwrap();
                assert_eq!(t, vec![false; 2]);
            } else {
                assert_eq!(w.env().steps_done(0), 25);
                let err = w.step(&[0; 6], &mut r, &mut t, &mut e).unwrap_err();
                assert!(err.contains("episode is over"), "{err}");
                w.reset(None, None).unwrap();
                assert_eq!((w.env().episode(1), w.env().steps_done(1)), (1, 0));
            }
        }
    }
}
