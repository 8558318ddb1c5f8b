//! A run of two stages in one command: the run its spec asks for, then a
//! refinement ([`Refine`]) that starts from the weights the first stage ended
//! with, as `trainer train --init-from FIRST_RUN ...` would.
//!
//! Folder layout of a run `DIR` with a refinement: `DIR/stage-1/` is the first
//! stage, a whole run folder of its own (spec, metrics, checkpoints); `DIR`
//! itself is the refinement's run folder, so `DIR`'s latest checkpoint is the
//! policy the run ends with and `trainer eval --checkpoint DIR` evaluates it.
//!
//! Each stage is [`crate::run::train`] unchanged, so a staged run computes
//! exactly what the two commands compute one after the other (the test
//! `a_staged_run_equals_its_two_commands` checks their checkpoints' headers and
//! tensor bytes), and each
//! stage resumes as any run does. The refinement starts once the first stage is
//! over: `DIR/spec.json` is written when it starts, which marks the first stage
//! done for a resume.

use crate::model::ObsSource;
use crate::run::{has_checkpoints, train, RunOptions, RunSpec, TrainError, TrainOutcome};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The second stage of a run: more training from the first stage's weights with
/// `agents` agents, a fresh optimiser, both learning rates decaying linearly to 0
/// over its `env_steps`, the near-miss charge against obstacles waived for an
/// agent at its goal (`EnvConfig::margin_waived_at_goal`), the agent-agent near-miss
/// charge waived within `agent_margin_waiver` of the goal
/// (`EnvConfig::agent_margin_waiver`), and shield distillation of weight
/// `distill_shield` (`TrainConfig::distill_shield`); everything else as the first
/// stage. trainer/SCALING.md, sections 4 and 7, has the runs that chose it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Refine {
    /// Agents per world in the refinement.
    pub agents: usize,
    /// Its env-step budget.
    pub env_steps: u64,
    /// Its shield-distillation weight (0: none).
    pub distill_shield: f32,
    /// Its agent-agent near-miss waiver near the goal (`EnvConfig::agent_margin_waiver`; 0: none).
    pub agent_margin_waiver: f32,
}

/// The transfer preset's refinement: 2.5M env-steps with 7 agents, shield distillation of
/// weight 1, the agent-agent near miss waived within 0.1 of the goal (trainer/SCALING.md,
/// section 7: the waiver keeps S at m = 50 as a longer refinement takes contacts off at every m).
pub const TRANSFER_REFINE: Refine =
    Refine { agents: 7, env_steps: 2_500_000, distill_shield: 1.0, agent_margin_waiver: 0.1 };

/// The first stage's folder inside a staged run's folder.
pub fn first_stage_dir(out: &Path) -> PathBuf {
    out.join("stage-1")
}

/// Whether a run of `spec` can be refined with another agent count: InforMARL's graph
/// network with its graph critic (an MLP's input or a concatenated-observation critic fixes N).
pub fn refinable(spec: &RunSpec) -> bool {
    spec.source == ObsSource::Graph && spec.model.critic_concat_agents.is_none()
}

impl Refine {
    /// The refinement's spec: `first` with this agent count and budget, the
    /// learning-rate decay, the waiver at the goal, and no early stop (the first
    /// stage's policy may already meet a `stop_at_success` goal).
    pub fn spec(&self, first: &RunSpec) -> RunSpec {
        let mut s = first.clone();
        s.env.agents = self.agents;
        s.env.margin_waived_at_goal = true;
        s.train.lr_decay = true;
        s.train.distill_shield = self.distill_shield;
        s.env.agent_margin_waiver = self.agent_margin_waiver;
        s.train.env_steps = self.env_steps;
        s.train.stop_at_success = None;
        s
    }

    /// Why `first` cannot be refined, if it cannot: the refinement changes the agent
    /// count, which only InforMARL's graph network (with its graph critic) allows.
    pub fn check(&self, first: &RunSpec) -> Result<(), String> {
        if self.agents == 0 {
            return Err("the refinement needs at least 1 agent".into());
        }
        if !refinable(first) {
            return Err(
                "a refinement stage changes the agent count, which only InforMARL's graph network allows".into()
            );
        }
        if self.env_steps < first.train.batch_world_steps() as u64 {
            return Err(format!(
                "the refinement's budget ({} env-steps) is less than one iteration ({} env-steps)",
                self.env_steps,
                first.train.batch_world_steps()
            ));
        }
        Ok(())
    }
}

/// What one stage of a staged run did (in all its invocations).
#[derive(Clone, Copy, Debug)]
pub struct StageDone {
    /// Iterations of the stage.
    pub iterations: u64,
    /// Env-steps of the stage.
    pub env_steps: u64,
    /// Wall-clock seconds of the stage across resumes.
    pub seconds: f64,
}

/// Trains `first` into `opts.out` and, when `refine` is given, refines it there
/// (first stage in [`first_stage_dir`]). Without `opts.resume` a folder that holds
/// checkpoints (of either stage) is refused rather than overwritten. Returns the outcome of the last stage
/// that ran and what the first stage did, when it had a folder of its own. A
/// first stage stopped short (`max_iterations`) returns without refining.
pub fn train_staged(
    first: &RunSpec,
    refine: Option<&Refine>,
    opts: &RunOptions,
) -> Result<(TrainOutcome, Option<StageDone>), TrainError> {
    let out = &opts.out;
    let stage1 = first_stage_dir(out);
    // Saved work is never overwritten: a folder with checkpoints, of either stage, needs --resume.
    if !opts.resume && (has_checkpoints(&stage1) || has_checkpoints(out)) {
        return Err(TrainError::Invalid(format!(
            "{} already holds a run; pass --resume to continue it, or another --out",
            out.display()
        )));
    }
    let Some(refine) = refine else { return train(first, opts).map(|o| (o, None)) };
    refine.check(first).map_err(TrainError::Invalid)?;
    let refining = opts.resume && out.join("spec.json").is_file();
    if refining && !stage1.is_dir() {
        return Err(TrainError::Invalid(format!(
            "--resume: {} holds a run of one stage (no stage-1/); resume it without the refinement \
             (--refine-env-steps 0)",
            out.display()
        )));
    }
    // What stage 1 did, and how many of this invocation's iterations it took.
    let (first_done, done_here) = if refining {
        let l = crate::plot::read_metrics(&stage1).ok().and_then(|v| v.last().cloned()).unwrap_or_default();
        (StageDone { iterations: l.iteration, env_steps: l.env_steps, seconds: l.time_s }, 0)
    } else {
        eprintln!("stage 1 of 2 -> {}", stage1.display());
        let o1 = RunOptions {
            out: stage1.clone(),
            resume: opts.resume && has_checkpoints(&stage1),
            progress: opts.progress,
            max_iterations: opts.max_iterations,
            collector: opts.collector,
            init_from: opts.init_from.clone(),
        };
        let o = train(first, &o1)?;
        if !o.finished {
            return Ok((o, None));
        }
        (StageDone { iterations: o.iterations, env_steps: o.env_steps, seconds: o.run_seconds }, o.iterations_here)
    };
    let second = refine.spec(first);
    eprintln!(
        "stage 2 of 2: refining with {} agents, {} env-steps, learning rates decaying to 0 -> {}",
        refine.agents,
        refine.env_steps,
        out.display()
    );
    let o2 = RunOptions {
        out: out.clone(),
        resume: has_checkpoints(out),
        progress: opts.progress,
        max_iterations: opts.max_iterations.map(|m| m.saturating_sub(done_here)),
        collector: opts.collector,
        init_from: Some(stage1),
    };
    train(&second, &o2).map(|o| (o, Some(first_done)))
}
