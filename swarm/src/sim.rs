//! The served world: K worlds of a `world_server::VecEnv` as a [`WorldSim`]
//! (`swarm serve`), one agent process per agent index. This is where the
//! swarm and the simulator meet: the simulator library knows nothing of the
//! swarm, and is used here through its public API only.
//!
//! Every world resets together at an episode start, so the K worlds share the
//! episode number, and swarm episode `e` is `VecEnv` episode `e` (`VecEnv::new`
//! starts episode 0, the first swarm episode resets to 1, exactly as the
//! trainer's in-process collector does). Agents draw their sampled actions from
//! that number (`policy::categorical::action_uniform(seed, e, w, i, t)`).
//! Every task is served: Coverage, Formation and Line assign goals in the world
//! at every step, and each agent's assigned goal reaches it in its sensor packet.

use shm_types::payload::{EpisodeMetrics as WireMetrics, MAX_OBSTACLES, MAX_SWARM_AGENTS, MAX_WORLDS};
use world_server::{ConfigError, EnvConfig, VecEnv};

use crate::sensing::WorldSnapshot;
use crate::world::WorldSim;

/// [`WorldSim`] over a [`VecEnv`] of K worlds `0..K`.
pub struct VecEnvSim {
    env: VecEnv,
    /// Actions converted for `VecEnv::step` `[K * N]`.
    actions: Vec<u8>,
    /// Sleep this long in every step (slows a run down for fault tests).
    pace: std::time::Duration,
}

impl VecEnvSim {
    /// K = `worlds` worlds of `cfg` for run `seed` (worlds `0..K`, episode 0 started).
    pub fn new(cfg: &EnvConfig, seed: u64, worlds: usize) -> Result<Self, ConfigError> {
        if cfg.agents > MAX_SWARM_AGENTS {
            return Err(ConfigError::new(
                "agents",
                format!("at most {MAX_SWARM_AGENTS} in the swarm, got {}", cfg.agents),
            ));
        }
        if cfg.obstacles_max > MAX_OBSTACLES {
            return Err(ConfigError::new(
                "obstacles",
                format!("at most {MAX_OBSTACLES} in the swarm, got {}", cfg.obstacles_max),
            ));
        }
        if worlds > MAX_WORLDS {
            return Err(ConfigError::new("worlds", format!("at most {MAX_WORLDS} in the swarm, got {worlds}")));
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

    fn goals_per_step(&self) -> bool {
        self.env.config().task.scenario().assignment() == world_server::scenarios::Assignment::EveryStep
    }

    /// Moves every world to `VecEnv` episode `episode` (resetting all worlds
    /// together; an episode number not ahead of the current one keeps it).
    fn reset(&mut self, episode: u64) {
        while self.env.episode(0) < episode {
            self.env.reset_all();
        }
    }

    fn snapshot(&self, w: usize, out: &mut WorldSnapshot) {
        let v = self.env.world(w);
        let zip = |x: &[f32], y: &[f32], o: &mut Vec<[f32; 2]>| {
            o.clear();
            o.extend(x.iter().zip(y).map(|(&a, &b)| [a, b]));
        };
        zip(v.pos_x, v.pos_y, &mut out.pos);
        zip(v.vel_x, v.vel_y, &mut out.vel);
        zip(v.goal_x, v.goal_y, &mut out.goal);
        zip(v.target_x, v.target_y, &mut out.targets);
        zip(v.obstacle_x, v.obstacle_y, &mut out.obstacles);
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
    /// fraction of worlds that completed the task.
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
            success_percent: (100.0 * s / kf) as f32,
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use world_server::Task;

    #[test]
    fn sim_mirrors_the_vec_env_and_shares_its_episode_numbers() {
        for task in [Task::Target, Task::Coverage, Task::Formation, Task::Line] {
            let cfg = EnvConfig { obstacles_min: 0, obstacles_max: 4, ..EnvConfig::new(task, 3, 4) };
            let mut sim = VecEnvSim::new(&cfg, 5, 4).unwrap();
            let mut reference = VecEnv::new(&cfg, 5, 0, 4).unwrap();
            sim.reset(1);
            reference.reset_all();
            assert_eq!(sim.env().episode(3), 1);
            assert_eq!(sim.goals_per_step(), task != Task::Target);
            let mut snap = WorldSnapshot::default();
            let mut rewards = vec![0.0; 12];
            let mut want = vec![0.0; 12];
            for step in 0..5u32 {
                for w in 0..4 {
                    sim.snapshot(w, &mut snap);
                    let v = reference.world(w);
                    assert_eq!(snap.obstacles.len(), v.obstacle_x.len());
                    for i in 0..3 {
                        assert_eq!(snap.pos[i], [v.pos_x[i], v.pos_y[i]]);
                        assert_eq!(snap.goal[i], [v.goal_x[i], v.goal_y[i]], "{task} assigned goal");
                        assert_eq!(snap.targets[i], [v.target_x[i], v.target_y[i]]);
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
    }

    #[test]
    fn too_many_agents_for_the_swarm_are_refused() {
        let e = VecEnvSim::new(&EnvConfig::new(Task::Target, MAX_SWARM_AGENTS + 1, 0), 0, 1).err().unwrap();
        assert_eq!(e.field, "agents");
    }
}
