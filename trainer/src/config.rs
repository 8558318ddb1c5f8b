//! One config struct for a training run. Every field has the authors' value
//! as its default (docs/REFERENCE.md "Training as the code runs it"), unless the
//! doc line says otherwise.

use crate::gae::TimeLimit;
use serde::{Deserialize, Serialize};

/// Everything that defines a MAPPO training run (the environment and model
/// configs travel beside it in the checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of everything random in the run (worlds, initial weights, action sampling, minibatch order).
    pub seed: u64,
    /// Parallel worlds stepped per rollout (authors: 128 `n_rollout_threads`).
    pub worlds: usize,
    /// Steps per rollout (authors: 25 `episode_length`, equal to the episode length).
    pub rollout_len: usize,
    /// Total environment steps (world steps) to train for (authors: 2e6 for N=3, 5e6 for N=7, 10).
    pub env_steps: u64,
    /// Adam learning rate of the actor (authors: 7e-4).
    pub lr_actor: f32,
    /// Adam learning rate of the critic (authors: 7e-4).
    pub lr_critic: f32,
    /// Adam epsilon (authors: 1e-5).
    pub adam_eps: f32,
    /// PPO epochs per rollout (authors: 10).
    pub ppo_epochs: usize,
    /// Minibatches per epoch (authors' `num_mini_batch`; 80 gives their 12 agent-chunks of 10 steps at N=3, K=128).
    pub num_mini_batch: usize,
    /// Length of the recurrent data chunks (authors: 10).
    pub chunk_len: usize,
    /// PPO clip range of the ratio and of the value change (authors: 0.2).
    pub clip: f32,
    /// Entropy bonus coefficient (authors: 0.01).
    pub entropy_coef: f32,
    /// Value loss coefficient (authors: 1).
    pub value_loss_coef: f32,
    /// Huber threshold of the value loss (authors: 10).
    pub huber_delta: f32,
    /// Global gradient-norm clip, per network (authors: 10).
    pub max_grad_norm: f32,
    /// Discount (authors: 0.99).
    pub gamma: f32,
    /// GAE lambda (authors: 0.95).
    pub gae_lambda: f32,
    /// How the 25-step time limit enters GAE (authors: terminal).
    pub time_limit: TimeLimit,
    /// Normalise value targets with running moments (authors: on, ValueNorm).
    pub value_norm: bool,
    /// Worker threads for rollouts and updates (this machine: 2). Results do not depend on it.
    pub threads: usize,
    /// Rollout iterations between checkpoints.
    pub checkpoint_every: usize,
    /// Rollout iterations between evaluations logged to the metrics file (0: never during training).
    pub eval_every: usize,
    /// Episodes per evaluation (during training, and of the final table).
    pub eval_episodes: usize,
    /// Stop early once a periodic greedy evaluation reaches this success rate in percent (None: run the whole budget).
    #[serde(default)]
    pub stop_at_success: Option<f32>,
    /// Agent counts to train with, one per iteration in turn (all worlds of an
    /// iteration share it); empty: the environment's agent count only (authors).
    /// InforMARL's network does not depend on N, so one policy learns from all.
    #[serde(default)]
    pub agent_mix: Vec<usize>,
    /// Train on the team reward divided by the agent count (the mean of the
    /// agents' rewards instead of their sum; authors: the sum), so that returns
    /// have one scale across agent counts. Evaluation reports the paper's reward.
    #[serde(default)]
    pub reward_per_agent: bool,
    /// Decay both learning rates linearly over the budget: iteration `i` of `n`
    /// updates with `lr * (1 - i / n)` (the authors' `use_linear_lr_decay`, off
    /// in their runs and by default here).
    #[serde(default)]
    pub lr_decay: bool,
    /// Shield distillation (Target only; 0: off, the authors' and the default): at
    /// every training step where the contact shield (`world_server::shield`, its
    /// default settings) would replace the greedy action of an agent within its
    /// `goal_zone` of the agent's own goal, the actor is also trained toward the
    /// shield's action with cross-entropy of this weight per sample, so that the
    /// policy alone learns what the deployment filter does at goals.
    #[serde(default)]
    pub distill_shield: f32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 1,
            worlds: 128,
            rollout_len: 25,
            env_steps: 2_000_000,
            lr_actor: 7e-4,
            lr_critic: 7e-4,
            adam_eps: 1e-5,
            ppo_epochs: 10,
            num_mini_batch: 80,
            chunk_len: 10,
            clip: 0.2,
            entropy_coef: 0.01,
            value_loss_coef: 1.0,
            huber_delta: 10.0,
            max_grad_norm: 10.0,
            gamma: 0.99,
            gae_lambda: 0.95,
            time_limit: TimeLimit::Terminal,
            value_norm: true,
            threads: 2,
            checkpoint_every: 10,
            eval_every: 25,
            eval_episodes: 100,
            stop_at_success: None,
            agent_mix: Vec::new(),
            reward_per_agent: false,
            lr_decay: false,
            distill_shield: 0.0,
        }
    }
}

/// Named sets of settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The authors' settings (docs/REFERENCE.md): 80 minibatches per epoch.
    Paper,
    /// Our measured fast setting: the same algorithm with one minibatch per epoch
    /// (the whole rollout), which learns Target several times faster per
    /// env-step and per second here (see trainer/README.md for the runs).
    Fast,
    /// Trained once, run with any number of agents: the fast setting with the
    /// mean in layer 0, obstacles drawn from 0..10 per episode and a training
    /// collision penalty of 10 that also applies to near misses (margin 0.04),
    /// 2M env-steps with up to 3 agents (the authors' 5M with more); then, in
    /// `trainer train`, a refinement stage of 2.5M env-steps with 7 agents,
    /// shield distillation and the agent near miss waived within 0.1 of the goal
    /// (trainer/SCALING.md, sections 4 and 7).
    Transfer,
}

impl Preset {
    /// The training config of this preset (its world and network choices: [`Preset::shape`]).
    pub fn config(self) -> TrainConfig {
        match self {
            Preset::Paper => TrainConfig::default(),
            Preset::Fast => TrainConfig { num_mini_batch: 1, ..TrainConfig::default() },
            Preset::Transfer => {
                TrainConfig { num_mini_batch: 1, env_steps: TRANSFER_ENV_STEPS, ..TrainConfig::default() }
            }
        }
    }

    /// The default env-step budget of a run with `agents` agents (the authors':
    /// 2M for N <= 3, 5M above). The transfer preset's own budget is measured for
    /// N <= 3 only (its collision margin makes it learn slower than without, and
    /// 2M env-steps is where seeds 1-3 had settled); with 7 agents and no margin,
    /// 640k env-steps left S at 0% (the return had only begun to rise), so above 3
    /// agents it keeps the authors' 5M.
    pub fn env_steps(self, agents: usize) -> u64 {
        match self {
            Preset::Transfer if agents <= 3 => TRANSFER_ENV_STEPS,
            _ if agents <= 3 => 2_000_000,
            _ => 5_000_000,
        }
    }
}

/// The transfer preset's env-step budget (N <= 3): the authors' budget at that N.
pub const TRANSFER_ENV_STEPS: u64 = 2_000_000;

/// A config that cannot run, naming the field and what to do.
#[derive(Debug, Clone, PartialEq)]
pub struct InvalidTrainConfig(pub String);

impl std::fmt::Display for InvalidTrainConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for InvalidTrainConfig {}

impl TrainConfig {
    /// The agent count of iteration `iteration` (0-based): `agent_mix` in turn
    /// (round robin, so that every stretch of iterations sees each count equally
    /// often), or `default` when the mix is empty.
    pub fn agents_at(&self, iteration: u64, default: usize) -> usize {
        if self.agent_mix.is_empty() {
            return default;
        }
        self.agent_mix[(iteration % self.agent_mix.len() as u64) as usize]
    }

    /// World-steps in one rollout (`worlds * rollout_len`).
    pub fn batch_world_steps(&self) -> usize {
        self.worlds * self.rollout_len
    }

    /// The factor on both learning rates in iteration `iteration` (0-based): 1
    /// without `lr_decay`, else `1 - iteration / iterations` over the budget's
    /// whole iterations (a resumed run with a larger budget follows the new
    /// budget's line from where it stands).
    pub fn lr_factor(&self, iteration: u64) -> f32 {
        if !self.lr_decay {
            return 1.0;
        }
        let n = (self.env_steps / self.batch_world_steps().max(1) as u64).max(1);
        (1.0 - iteration.min(n) as f64 / n as f64) as f32
    }

    /// Recurrent chunks in one rollout.
    pub fn chunks(&self) -> usize {
        self.batch_world_steps() / self.chunk_len.max(1)
    }

    /// Checks that the run is possible; the error names the field.
    pub fn validate(&self) -> Result<(), InvalidTrainConfig> {
        let e = |m: String| Err(InvalidTrainConfig(m));
        let pos = [
            ("worlds", self.worlds),
            ("rollout_len", self.rollout_len),
            ("ppo_epochs", self.ppo_epochs),
            ("num_mini_batch", self.num_mini_batch),
            ("chunk_len", self.chunk_len),
            ("threads", self.threads),
            ("checkpoint_every", self.checkpoint_every),
            ("eval_episodes", self.eval_episodes),
        ];
        for (name, v) in pos {
            if v == 0 {
                return e(format!("{name} must be at least 1"));
            }
        }
        let fin = [
            ("lr_actor", self.lr_actor),
            ("lr_critic", self.lr_critic),
            ("adam_eps", self.adam_eps),
            ("clip", self.clip),
            ("entropy_coef", self.entropy_coef),
            ("value_loss_coef", self.value_loss_coef),
            ("huber_delta", self.huber_delta),
            ("max_grad_norm", self.max_grad_norm),
            ("gamma", self.gamma),
            ("gae_lambda", self.gae_lambda),
            ("distill_shield", self.distill_shield),
        ];
        for (name, v) in fin {
            if !v.is_finite() || v < 0.0 {
                return e(format!("{name} = {v}: must be a finite non-negative number"));
            }
        }
        if self.lr_actor == 0.0 || self.lr_critic == 0.0 || self.huber_delta == 0.0 {
            return e("lr_actor, lr_critic and huber_delta must be positive".into());
        }
        if self.gamma > 1.0 || self.gae_lambda > 1.0 {
            return e("gamma and gae_lambda must lie in [0, 1]".into());
        }
        if let Some(s) = self.stop_at_success {
            if !(0.0..=100.0).contains(&s) {
                return e(format!("stop_at_success = {s}: must be a percentage in [0, 100]"));
            }
            if self.eval_every == 0 {
                return e("stop_at_success needs periodic evaluations: set eval_every >= 1".into());
            }
        }
        if self.agent_mix.contains(&0) {
            return e("agent_mix: every agent count must be at least 1".into());
        }
        let steps = self.batch_world_steps();
        if steps % self.chunk_len != 0 {
            return e(format!(
                "impossible batch split: worlds * rollout_len = {steps} is not a multiple of chunk_len = {}",
                self.chunk_len
            ));
        }
        if self.chunks() % self.num_mini_batch != 0 {
            return e(format!(
                "impossible batch split: {} chunks of {} steps do not divide into num_mini_batch = {} equal minibatches (choose a divisor of {})",
                self.chunks(),
                self.chunk_len,
                self.num_mini_batch,
                self.chunks()
            ));
        }
        if self.env_steps < steps as u64 {
            return e(format!("env_steps = {} is less than one rollout ({steps} world-steps)", self.env_steps));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_match_the_authors_batch() {
        let c = TrainConfig::default();
        c.validate().unwrap();
        assert_eq!(c.chunks(), 320);
        // 320 world-chunks / 80 minibatches = 4 world-chunks = 12 agent-chunks at N = 3.
        assert_eq!(c.chunks() / c.num_mini_batch * 3, 12);
    }

    #[test]
    fn impossible_split_names_the_field() {
        let c = TrainConfig { num_mini_batch: 7, ..Default::default() };
        let err = c.validate().unwrap_err().to_string();
        assert!(err.contains("num_mini_batch"), "{err}");
        let c = TrainConfig { chunk_len: 7, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("chunk_len"));
        let c = TrainConfig { gamma: f32::NAN, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().contains("gamma"));
    }
}
