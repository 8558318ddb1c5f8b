//! Recipes: the [`RunSpec`] of a method on a task with a preset, as
//! `trainer train` and `trainer experiment` build it before their own overrides.

use crate::algo::AlgorithmKind;
use crate::config::Preset;
use crate::model::ObsSource;
use crate::run::RunSpec;
use crate::stages::{Refine, TRANSFER_REFINE};
use policy::{Layer0Agg, ModelConfig};
use world_server::{EnvConfig, ObsMode, Task};

/// What is trained: InforMARL (graph network, local observations), or the
/// RMAPPO baseline (MLP/GRU over a flat observation mode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// InforMARL.
    Informarl,
    /// InforMARL whose critic reads the concatenated local observations (the paper's critic ablation).
    InformarlConcatCritic,
    /// RMAPPO with the given observation mode.
    Rmappo(ObsMode),
    /// An off-policy baseline (MADDPG, MATD3, QMIX, VDN or a recurrent variant;
    /// trainer/BASELINES.md) with the given observation mode and the authors' settings.
    OffPolicy(AlgorithmKind, ObsMode),
}

impl Method {
    /// Short label used in run folders and tables.
    pub fn label(self) -> String {
        match self {
            Method::Informarl => "informarl".into(),
            Method::InformarlConcatCritic => "informarl-concat-critic".into(),
            Method::Rmappo(m) => format!("rmappo-{}", m.name()),
            Method::OffPolicy(k, m) => format!("{}-{}", k.name(), m.name()),
        }
    }

    /// The method of a [`Method::label`] (`informarl`, `rmappo-global`, `qmix-global`, ...).
    pub fn parse(label: &str) -> Result<Method, String> {
        let known = || {
            let mut v = vec!["informarl".to_string(), "informarl-concat-critic".into()];
            for k in std::iter::once("rmappo").chain(OFF_POLICY_KINDS.iter().map(|k| k.name())) {
                v.extend(ObsMode::ALL.map(|m| format!("{k}-{}", m.name())));
            }
            v.join(", ")
        };
        match label {
            "informarl" => return Ok(Method::Informarl),
            "informarl-concat-critic" => return Ok(Method::InformarlConcatCritic),
            _ => {}
        }
        let err = || format!("unknown method {label:?}; known: {}", known());
        let (algo, mode) = ObsMode::ALL
            .into_iter()
            .find_map(|m| Some((label.strip_suffix(m.name())?.strip_suffix('-')?, m)))
            .ok_or_else(err)?;
        if algo == "rmappo" {
            return Ok(Method::Rmappo(mode));
        }
        OFF_POLICY_KINDS.iter().find(|k| k.name() == algo).map(|&k| Method::OffPolicy(k, mode)).ok_or_else(err)
    }
}

/// The off-policy baselines, in the paper's table order.
pub const OFF_POLICY_KINDS: [AlgorithmKind; 8] = [
    AlgorithmKind::Maddpg,
    AlgorithmKind::Rmaddpg,
    AlgorithmKind::Matd3,
    AlgorithmKind::Rmatd3,
    AlgorithmKind::Qmix,
    AlgorithmKind::Rqmix,
    AlgorithmKind::Vdn,
    AlgorithmKind::Rvdn,
];

impl Preset {
    /// The preset's choices of world and network (beside its [`Preset::config`]).
    /// `Transfer` trains for any agent count: obstacles drawn from 0..10, a
    /// collision penalty of [`TRANSFER_COLLISION_PENALTY`] that also applies to
    /// near misses within [`TRANSFER_COLLISION_MARGIN`] of contact, and the mean
    /// over sensed entities in layer 0 (the scale of the aggregate does not grow
    /// with the number of neighbours; trainer/SCALING.md).
    pub fn shape(self, env: &mut EnvConfig, model: &mut ModelConfig) {
        if self == Preset::Transfer {
            env.obstacles_min = 0;
            env.obstacles_max = 10;
            env.collision_penalty = Some(TRANSFER_COLLISION_PENALTY);
            env.collision_margin = TRANSFER_COLLISION_MARGIN;
            model.layer0_agg = Layer0Agg::Mean;
        }
    }

    /// The refinement stage that follows the preset's run ([`crate::stages`]):
    /// [`TRANSFER_REFINE`] for `Transfer`, none for the others.
    pub fn refine(self) -> Option<Refine> {
        (self == Preset::Transfer).then_some(TRANSFER_REFINE)
    }
}

/// The transfer preset's training collision penalty (the paper's is 5).
pub const TRANSFER_COLLISION_PENALTY: f32 = 10.0;

/// The transfer preset's collision margin: its penalty also applies to agents
/// (and obstacles) closer than the contact distance plus this. With it, seeds 1-3
/// at 2M env-steps collided 11-28% less per agent at m = 15 ... 3 than the
/// preset without it at 640k, and took about four times as many env-steps to first
/// reach S >= 99% in the periodic evaluation (1.1-1.4M against 0.24-0.32M;
/// trainer/SCALING.md, section 3). Its upper bound, 0.04, is also about the most
/// that keeps every goal reachable without the penalty: goals lie at least 0.1
/// from obstacles, and an agent counts as at its goal within 0.05.
pub const TRANSFER_COLLISION_MARGIN: f32 = world_server::MAX_COLLISION_MARGIN;

/// Coverage trains without a collision penalty (evaluations keep the task's 1):
/// with 3 agents, the fast preset and 480k env-steps, greedy S was 100% trained
/// with 0, 70% with the task's 1 and 0% with Target's 5 (trainer/README.md).
pub const COVERAGE_TRAINING_COLLISION_PENALTY: f32 = 0.0;

/// The spec of `method` on `task` with `agents` agents (and the task's default
/// obstacles) under `preset`, seed `seed`; the budget is the preset's for that N.
pub fn spec(task: Task, agents: usize, method: Method, preset: Preset, seed: u64) -> Result<RunSpec, String> {
    let mut env = EnvConfig { task, agents, ..EnvConfig::default() };
    let mut model = ModelConfig::default();
    let mut train = preset.config();
    train.seed = seed;
    train.env_steps = preset.env_steps(agents);
    preset.shape(&mut env, &mut model);
    if task == Task::Coverage && env.collision_penalty.is_none() {
        env.collision_penalty = Some(COVERAGE_TRAINING_COLLISION_PENALTY);
    }
    let source = match method {
        Method::Informarl => ObsSource::Graph,
        Method::InformarlConcatCritic => {
            model.critic_concat_agents = Some(agents);
            train.agent_mix.clear();
            ObsSource::Graph
        }
        Method::Rmappo(mode) => {
            model = flat_model(&env, mode)?;
            // An MLP's input width fixes N: no agent mix.
            train.agent_mix.clear();
            train.reward_per_agent = false;
            ObsSource::Flat(mode)
        }
        Method::OffPolicy(kind, mode) => {
            model = flat_model(&env, mode)?;
            train.agent_mix.clear();
            train.reward_per_agent = false;
            // An iteration is one episode of every world: 128 worlds for the MLP
            // variants, one for the recurrent ones (whose buffers hold episodes), with
            // checkpoints and evaluations as often in env-steps as with 128 worlds.
            if kind.is_recurrent() {
                train.worlds = 1;
                train.checkpoint_every *= 128;
                train.eval_every *= 128;
            } else {
                train.worlds = 128;
            }
            // MAPPO's minibatch split does not apply.
            train.num_mini_batch = 1;
            train.chunk_len = train.rollout_len;
            let oc = crate::offpolicy::OffPolicyConfig::authors(kind);
            return Ok(RunSpec {
                env,
                algorithm: kind,
                model,
                source: ObsSource::Flat(mode),
                train,
                offpolicy: Some(oc),
            });
        }
    };
    Ok(RunSpec { env, algorithm: AlgorithmKind::Mappo, model, source, train, offpolicy: None })
}

/// The MLP/GRU network over flat observations of `mode` in the worlds of `env`.
fn flat_model(env: &EnvConfig, mode: ObsMode) -> Result<ModelConfig, String> {
    let probe = world_server::VecEnv::new(env, 0, 0, 1).map_err(|e| e.to_string())?;
    Ok(ModelConfig::mlp(probe.obs_dim(mode), env.agents))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_trains_without_the_collision_penalty_and_target_with_its_own() {
        let cov = spec(Task::Coverage, 3, Method::Informarl, Preset::Fast, 1).unwrap();
        assert_eq!(cov.env.collision_penalty, Some(COVERAGE_TRAINING_COLLISION_PENALTY));
        // Evaluations report the task's own reward (penalty 1).
        assert_eq!(cov.env.with_paper_reward().collision_penalty, None);
        let tgt = spec(Task::Target, 3, Method::Informarl, Preset::Fast, 1).unwrap();
        assert_eq!(tgt.env.collision_penalty, None);
        let tr = spec(Task::Target, 3, Method::Informarl, Preset::Transfer, 1).unwrap();
        assert_eq!(tr.env.collision_penalty, Some(TRANSFER_COLLISION_PENALTY));
        assert_eq!(tr.env.collision_margin, TRANSFER_COLLISION_MARGIN);
        // Evaluations count contacts only, with the paper's penalty.
        assert_eq!(tr.env.with_paper_reward().collision_margin, 0.0);
        assert_eq!(tr.env.with_paper_reward().collision_penalty, None);
        assert_eq!(tr.train.env_steps, crate::config::TRANSFER_ENV_STEPS);
        // The other presets train with contacts only.
        assert_eq!(tgt.env.collision_margin, 0.0);
    }
}
