//! The world server of the swarm runtime (`world-server serve`): K worlds of a
//! [`VecEnv`] driven by `swarm::run_world_server`, one agent process per agent
//! index.
//!
//! [`VecEnvSim`] is the `swarm::WorldSim` over a `VecEnv`: every world resets
//! together at an episode start, so the K worlds share the episode number, and
//! swarm episode `e` is `VecEnv` episode `e` (`VecEnv::new` starts episode 0, the
//! first swarm episode resets to 1, exactly as the trainer's in-process collector
//! does). Agents draw their sampled actions from that number
//! (`policy::categorical::action_uniform(seed, e, w, i, t)`).

use shm_types::payload::{AgentStates, EntityStates, EpisodeMetrics as WireMetrics, MAX_AGENTS, MAX_OBSTACLES};
use swarm::WorldSim;

use crate::config::{ConfigError, EnvConfig, Task};
use crate::vec_env::VecEnv;

/// `swarm::WorldSim` over a [`VecEnv`] of K worlds `0..K`.
pub struct VecEnvSim {
    env: VecEnv,
    /// Actions converted for `VecEnv::step` `[K * N]`.
    actions: Vec<u8>,
    /// Sleep this long in every step (slows a run down for fault tests).
    pace: std::time::Duration,
}

impl VecEnvSim {
    /// K = `worlds` worlds of `cfg` for run `seed` (worlds `0..K`, episode 0 started).
    /// Only the Target task is served: the other tasks assign goals centrally at
    /// every step, which no agent could know by itself.
    pub fn new(cfg: &EnvConfig, seed: u64, worlds: usize) -> Result<Self, ConfigError> {
        if cfg.task != Task::Target {
            return Err(ConfigError::new(
                "task",
                format!("the swarm serves only `target` ({} assigns goals centrally every step)", cfg.task),
            ));
        }
        if cfg.agents > MAX_AGENTS {
            return Err(ConfigError::new("agents", format!("at most {MAX_AGENTS} in the swarm, got {}", cfg.agents)));
        }
        if cfg.obstacles_max > MAX_OBSTACLES {
            return Err(ConfigError::new(
                "obstacles",
                format!("at most {MAX_OBSTACLES} in the swarm, got {}", cfg.obstacles_max),
            ));
        }
        if worlds > shm_types::payload::MAX_WORLDS {
            return Err(ConfigError::new(
                "worlds",
                format!("at most {} in the swarm, got {worlds}", shm_types::payload::MAX_WORLDS),
            ));
        }
        let env = VecEnv::new(cfg, seed, 0, worlds)?;
        Ok(VecEnvSim { actions: vec![0; worlds * cfg.agents], env, pace: std::time::Duration::ZERO })
    }

    /// Sleeps `pace` in every step (fault tests watch a slowed-down run).
    pub fn with_pace(mut self, pace: std::time::Duration) -> Self {
        self.pace = pace;
        self
    }

    /// The worlds.
    pub fn env(&self) -> &VecEnv {
        &self.env
    }
}

impl WorldSim for VecEnvSim {
    fn worlds(&self) -> usize {
        self.env.worlds()
    }

    fn agents(&self) -> usize {
        self.env.agents()
    }

    fn obstacles(&self) -> usize {
        self.env.config().obstacles_max
    }

    fn episode_len(&self) -> usize {
        self.env.config().episode_len
    }

    /// Moves every world to `VecEnv` episode `episode` (resetting all worlds
    /// together; an episode number not ahead of the current one keeps it).
    fn reset(&mut self, episode: u64) {
        while self.env.episode(0) < episode {
            self.env.reset_all();
        }
    }

    fn write_entities(&self, out: &mut [EntityStates]) {
        for (w, row) in out.iter_mut().enumerate() {
            let v = self.env.world(w);
            for i in 0..v.target_x.len() {
                row.goal[i] = [v.target_x[i], v.target_y[i]];
            }
            for o in 0..v.obstacle_x.len() {
                row.obstacle[o] = [v.obstacle_x[o], v.obstacle_y[o]];
            }
            row.obstacles = v.obstacle_x.len() as u32;
        }
    }

    fn write_agents(&self, out: &mut [AgentStates]) {
        for (w, row) in out.iter_mut().enumerate() {
            let v = self.env.world(w);
            for i in 0..v.pos_x.len() {
                row.pos[i] = [v.pos_x[i], v.pos_y[i]];
                row.vel[i] = [v.vel_x[i], v.vel_y[i]];
            }
        }
    }

    /// `actions[w * N + i]` (the loop has replaced out-of-range ones by no-ops).
    fn step(&mut self, actions: &[u32], rewards: &mut [f32]) {
        for (dst, &a) in self.actions.iter_mut().zip(actions) {
            *dst = if (a as usize) < shm_types::NUM_ACTIONS { a as u8 } else { 0 };
        }
        if !self.pace.is_zero() {
            std::thread::sleep(self.pace);
        }
        self.env.step(&self.actions, rewards);
    }

    /// Means over the K worlds of the episode's reward, T and #col; S as the
    /// fraction of worlds where every agent reached its goal.
    fn episode_metrics(&self) -> WireMetrics {
        let k = self.env.worlds();
        let (mut r, mut t, mut c, mut s) = (0f64, 0f64, 0f64, 0f64);
        for w in 0..k {
            let m = self.env.episode_metrics(w);
            r += m.reward as f64;
            t += m.t as f64;
            c += m.col as f64;
            s += m.success as u8 as f64;
        }
        let kf = k.max(1) as f64;
        WireMetrics {
            reward: (r / kf) as f32,
            time_fraction: (t / kf) as f32,
            collisions: (c / kf) as f32,
            success: (s / kf) as f32,
            ..Default::default()
        }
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

    #[test]
    fn obstacle_counts_and_ranges_parse() {
        assert_eq!(parse_obstacles("3").unwrap(), (3, 3));
        assert_eq!(parse_obstacles("0..10").unwrap(), (0, 10));
        for bad in ["", "x", "3..", "5..2", "-1"] {
            assert_eq!(parse_obstacles(bad).unwrap_err().field, "obstacles", "{bad}");
        }
    }

    #[test]
    fn sim_mirrors_the_vec_env_and_shares_its_episode_numbers() {
        let cfg = EnvConfig { obstacles_min: 0, obstacles_max: 4, ..EnvConfig::new(Task::Target, 3, 4) };
        let mut sim = VecEnvSim::new(&cfg, 5, 4).unwrap();
        let mut reference = VecEnv::new(&cfg, 5, 0, 4).unwrap();
        sim.reset(1);
        reference.reset_all();
        assert_eq!(sim.env().episode(3), 1);
        let mut ents = vec![EntityStates::default(); 4];
        let mut agents = vec![AgentStates::default(); 4];
        sim.write_entities(&mut ents);
        let mut rewards = vec![0.0; 12];
        let mut want = vec![0.0; 12];
        for step in 0..5u32 {
            sim.write_agents(&mut agents);
            for w in 0..4 {
                let v = reference.world(w);
                assert_eq!(ents[w].obstacles as usize, v.obstacle_x.len());
                for i in 0..3 {
                    assert_eq!(agents[w].pos[i], [v.pos_x[i], v.pos_y[i]]);
                    assert_eq!(ents[w].goal[i], [v.target_x[i], v.target_y[i]]);
                }
            }
            let a: Vec<u32> = (0..12).map(|x| (x + step) % 5).collect();
            sim.step(&a, &mut rewards);
            reference.step(&a.iter().map(|&x| x as u8).collect::<Vec<_>>(), &mut want);
            assert_eq!(rewards, want);
        }
        let m = sim.episode_metrics();
        let mean = (0..4).map(|w| reference.episode_metrics(w).reward).sum::<f32>() / 4.0;
        assert!((m.reward - mean).abs() < 1e-4, "{} vs {mean}", m.reward);
        sim.reset(3);
        assert_eq!(sim.env().episode(0), 3);
    }

    #[test]
    fn only_target_is_served() {
        let e = VecEnvSim::new(&EnvConfig::new(Task::Coverage, 3, 0), 0, 1).err().unwrap();
        assert_eq!(e.field, "task");
    }
}
