//! MAPPO as an [`Algorithm`]: the network ([`Model`]: InforMARL's GNN actor
//! and critic, or the RMAPPO baselines' MLPs), its optimiser state
//! ([`Learner`]), the collectors it rolls out with, one iteration = one
//! rollout ([`crate::rollout`]) + one update ([`crate::ppo`]), and its
//! checkpoints ([`crate::ckpt`]).

use crate::algo::{AlgoStats, Algorithm, IterationReport};
use crate::ckpt::{self, RunState};
use crate::eval::evaluate;
use crate::gae::TimeLimit;
use crate::model::Model;
use crate::ppo::Learner;
use crate::rollout::Collector;
use crate::run::{CollectorKind, RunOptions, RunSpec, TrainError};
use crate::swarm_collect::SwarmCollector;
use std::path::Path;
use std::time::Instant;
use world_server::{EnvConfig, MetricsSummary};

/// MAPPO's statistics of one update (the metrics line's fixed names).
pub use crate::ppo::UpdateStats as MappoStats;

/// A MAPPO training run in progress.
pub struct Mappo {
    spec: RunSpec,
    /// The actor and critic being trained.
    pub model: Model,
    /// Optimiser and value-normaliser state.
    pub learner: Learner,
    collectors: Collectors,
    swarm: Option<SwarmCollector>,
}

impl Mappo {
    /// A fresh run, a run resumed from the newest checkpoint of `opts.out`, or a
    /// new run from the weights of `opts.init_from`; and the iteration it starts at.
    pub fn start(spec: &RunSpec, opts: &RunOptions) -> Result<(Self, u64), TrainError> {
        let cfg = &spec.train;
        let fresh = || -> Result<(Model, Learner, u64), TrainError> {
            let model = Model::new(spec.model.clone(), spec.source, cfg.seed).map_err(TrainError::Invalid)?;
            let learner = Learner::new(&model, cfg);
            Ok((model, learner, 0))
        };
        let (model, learner, iteration) = if opts.resume {
            match ckpt::latest(&opts.out).map_err(TrainError::Invalid)? {
                Some(path) => {
                    let st = ckpt::load(&path).map_err(TrainError::Invalid)?;
                    let (model, learner, it) = st.into_parts(spec, cfg)?;
                    eprintln!("resuming from {} (iteration {it})", path.display());
                    (model, learner, it)
                }
                None => fresh()?,
            }
        } else if let Some(init) = &opts.init_from {
            let path = ckpt::resolve(init).map_err(|e| TrainError::Invalid(format!("--init-from: {e}")))?;
            let (from, model) =
                ckpt::load_model(&path).map_err(|e| TrainError::Invalid(format!("--init-from: {e}")))?;
            if from.model != spec.model || from.source != spec.source {
                return Err(TrainError::Invalid(format!(
                    "--init-from: {} holds another network ({:?}, {:?}) than this run's ({:?}, {:?})",
                    path.display(),
                    from.model,
                    from.source,
                    spec.model,
                    spec.source
                )));
            }
            eprintln!("starting from the weights of {}", path.display());
            let learner = Learner::new(&model, cfg);
            (model, learner, 0)
        } else {
            fresh()?
        };
        if !cfg.agent_mix.is_empty() && (!model.uses_graph() || spec.model.critic_concat_agents.is_some()) {
            return Err(TrainError::Invalid(
                "training config: agent_mix needs the InforMARL network with its graph critic (an RMAPPO network's \
                 or a concatenated-observation critic's inputs fix N)"
                    .into(),
            ));
        }
        if cfg.distill_shield > 0.0 && spec.env.task != world_server::Task::Target {
            return Err(TrainError::Invalid(format!(
                "training config: distill_shield learns from the contact shield, which is for the target task, not {}",
                spec.env.task.name()
            )));
        }
        if let Some(n) = spec.model.critic_concat_agents {
            if n != spec.env.agents {
                return Err(TrainError::Invalid(format!(
                    "model config: the concatenated-observation critic is built for {n} agents, the worlds have {}",
                    spec.env.agents
                )));
            }
        }
        let total_iters = cfg.env_steps / cfg.batch_world_steps() as u64;
        let swarm = match opts.collector {
            CollectorKind::InProcess => None,
            CollectorKind::Swarm => {
                if spec.env.task != world_server::Task::Target
                    || !model.uses_graph()
                    || cfg.rollout_len != spec.env.episode_len
                    || !cfg.agent_mix.is_empty()
                {
                    return Err(TrainError::Invalid(
                        "--collector swarm trains InforMARL on the Target task with one episode per rollout and one agent count"
                            .into(),
                    ));
                }
                let episodes = (total_iters.saturating_sub(iteration)).max(1);
                Some(
                    SwarmCollector::launch(
                        &spec.env,
                        cfg.seed,
                        cfg.worlds,
                        iteration + 1,
                        episodes,
                        &opts.out.join("swarm-logs"),
                    )
                    .map_err(TrainError::Io)?,
                )
            }
        };
        let m = Mappo { spec: spec.clone(), model, learner, collectors: Collectors::default(), swarm };
        Ok((m, iteration))
    }
}

impl Algorithm for Mappo {
    fn name(&self) -> &'static str {
        "mappo"
    }

    fn iterate(&mut self, iteration: u64) -> Result<IterationReport, TrainError> {
        let (spec, cfg) = (&self.spec, &self.spec.train);
        let bootstrap = cfg.time_limit == TimeLimit::Bootstrap;
        let t0 = Instant::now();
        let collector = self.collectors.get(spec, cfg.agents_at(iteration, spec.env.agents), iteration, &self.model)?;
        let mut ro = match &mut self.swarm {
            None => collector.collect(&self.model, cfg.seed, cfg.rollout_len, bootstrap, false, cfg.threads),
            Some(sw) => {
                sw.collect(collector, &self.model, iteration + 1, cfg.rollout_len, bootstrap).map_err(TrainError::Io)?
            }
        };
        let rollout_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let stats = self
            .learner
            .update(&mut self.model, &mut ro, cfg, iteration)
            .map_err(|e| TrainError::Numeric(e.to_string()))?;
        let update_s = t1.elapsed().as_secs_f64();
        Ok(IterationReport {
            agents: ro.n,
            env_steps: self.env_steps_per_iteration(),
            rollout_s,
            update_s,
            episodes: std::mem::take(&mut ro.episodes),
            stats: AlgoStats::Mappo(stats),
        })
    }

    fn env_steps_per_iteration(&self) -> u64 {
        self.spec.train.batch_world_steps() as u64
    }

    fn evaluate(&self, env: &EnvConfig, episodes: usize, seed: u64, threads: usize) -> Result<MetricsSummary, String> {
        evaluate(&self.model, env, episodes, seed, threads)
    }

    fn save(&self, out: &Path, iteration: u64, env_steps: u64) -> Result<(), TrainError> {
        ckpt::save(out, &RunState::capture(&self.model, &self.learner, iteration, env_steps))
    }

    fn finish(&mut self) {
        if let Some(sw) = &self.swarm {
            eprintln!(
                "swarm collector: largest |logp(agent) - logp(trainer)| {:.2e}; {} actions filled with no-op by the world",
                sw.max_logp_gap, sw.missed_actions
            );
        }
        self.swarm = None;
    }

    fn model(&self) -> Option<&Model> {
        Some(&self.model)
    }
}

/// The in-process collectors of a run: one per agent count it trains with.
#[derive(Default)]
struct Collectors {
    by_agents: std::collections::BTreeMap<usize, Collector>,
}

impl Collectors {
    /// The collector of `n` agents, ready for iteration `iteration` (0-based): made on
    /// first use, its worlds moved to the episodes a run that did every earlier
    /// iteration would have reached (episode e of every world is drawn from
    /// (seed, world, e); a resumed run continues where it left off).
    fn get(&mut self, spec: &RunSpec, n: usize, iteration: u64, model: &Model) -> Result<&mut Collector, TrainError> {
        let cfg = &spec.train;
        if let std::collections::btree_map::Entry::Vacant(v) = self.by_agents.entry(n) {
            let env = EnvConfig { agents: n, ..spec.env.clone() };
            let mut c = Collector::new(&env, cfg.seed, cfg.worlds, model).map_err(TrainError::Invalid)?;
            c.set_distill(crate::rollout::distill_shield(cfg.distill_shield)).map_err(TrainError::Invalid)?;
            let episodes_per_iter = (cfg.rollout_len / spec.env.episode_len) as u64;
            let done_with_n = if cfg.agent_mix.is_empty() {
                iteration
            } else {
                (0..iteration).filter(|&it| cfg.agents_at(it, spec.env.agents) == n).count() as u64
            };
            c.seek_episodes(done_with_n * episodes_per_iter);
            v.insert(c);
        }
        Ok(self.by_agents.get_mut(&n).expect("inserted above"))
    }
}
