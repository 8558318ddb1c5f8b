//! Run checkpoints: one `policy::checkpoint` file (safetensors) per
//! checkpoint. The actor and critic weights are stored under their layer
//! names, readable by any safetensors tool and loadable by `agent-proc`;
//! the extra tensors and metadata hold everything a bit-for-bit resume
//! needs (Adam moments, value-normaliser state, iteration) and the run's
//! spec, with a checksum of all tensor values (so that flipped bits in the
//! data are caught, not only a broken structure).
//!
//! Files are written to a temporary name and renamed, so a kill at any
//! moment leaves every earlier checkpoint intact.

use crate::config::TrainConfig;
use crate::model::Model;
use crate::ppo::Learner;
use crate::run::{RunSpec, TrainError};
use crate::valuenorm::ValueNorm;
use policy::checkpoint::{Checkpoint, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Version of the run state kept in a checkpoint's metadata (`meta.run_version`).
pub const RUN_VERSION: u32 = 1;

/// Scalar state stored as JSON metadata.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Scalars {
    iteration: u64,
    env_steps: u64,
    value_norm: ValueNorm,
    actor_adam_t: u64,
    critic_adam_t: u64,
}

/// Everything a checkpoint holds.
pub struct RunState {
    /// The run's spec (set by [`load`]).
    pub spec: Option<RunSpec>,
    /// Iterations done.
    pub iteration: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// Actor parameters.
    pub actor: Vec<f32>,
    /// Critic parameters.
    pub critic: Vec<f32>,
    /// Adam first and second moments and step count of the actor.
    pub actor_adam: (Vec<f32>, Vec<f32>, u64),
    /// Adam first and second moments and step count of the critic.
    pub critic_adam: (Vec<f32>, Vec<f32>, u64),
    /// Value normaliser.
    pub value_norm: ValueNorm,
}

impl RunState {
    /// Snapshot of a run in progress.
    pub fn capture(model: &Model, learner: &Learner, iteration: u64, env_steps: u64) -> Self {
        let (a, c) = (&learner.actor_adam, &learner.critic_adam);
        RunState {
            spec: None,
            iteration,
            env_steps,
            actor: model.actor_params.clone(),
            critic: model.critic_params.clone(),
            actor_adam: (a.m.clone(), a.v.clone(), a.t),
            critic_adam: (c.m.clone(), c.v.clone(), c.t),
            value_norm: learner.value_norm.clone(),
        }
    }

    /// Rebuilds the model and the learner of `spec` from this state.
    pub fn into_parts(self, spec: &RunSpec, cfg: &TrainConfig) -> Result<(Model, Learner, u64), TrainError> {
        let model = Model::from_params(spec.model.clone(), spec.source, self.actor, self.critic)
            .map_err(TrainError::Invalid)?;
        let mut learner = Learner::new(&model, cfg);
        restore_adam(&mut learner.actor_adam, self.actor_adam, "actor")?;
        restore_adam(&mut learner.critic_adam, self.critic_adam, "critic")?;
        learner.value_norm = self.value_norm;
        Ok((model, learner, self.iteration))
    }
}

/// Puts saved Adam moments back, checking their sizes.
fn restore_adam(adam: &mut policy::Adam, (m, v, t): (Vec<f32>, Vec<f32>, u64), which: &str) -> Result<(), TrainError> {
    if m.len() != adam.m.len() || v.len() != adam.v.len() {
        return Err(TrainError::Invalid(format!(
            "checkpoint: the {which}'s optimiser state has {} entries, the network {}",
            m.len(),
            adam.m.len()
        )));
    }
    adam.m = m;
    adam.v = v;
    adam.t = t;
    Ok(())
}

/// FNV-1a over the values of the named tensors, in order.
fn checksum<'a>(parts: impl IntoIterator<Item = (&'a str, &'a [f32])>) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, data) in parts {
        for b in name.bytes().chain(data.iter().flat_map(|x| x.to_le_bytes())) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

fn checksum_of(ck: &Checkpoint) -> String {
    let fixed = [("actor", ck.actor.as_slice()), ("critic", ck.critic.as_slice())];
    checksum(fixed.into_iter().chain(ck.extra.iter().map(|(k, t)| (k.as_str(), t.data.as_slice()))))
}

/// The `policy` checkpoint of a state (with its spec).
pub fn to_checkpoint(spec: &RunSpec, st: &RunState) -> Checkpoint {
    let mut extra = BTreeMap::new();
    extra.insert("actor.adam.m".to_string(), Tensor::vector(st.actor_adam.0.clone()));
    extra.insert("actor.adam.v".to_string(), Tensor::vector(st.actor_adam.1.clone()));
    extra.insert("critic.adam.m".to_string(), Tensor::vector(st.critic_adam.0.clone()));
    extra.insert("critic.adam.v".to_string(), Tensor::vector(st.critic_adam.1.clone()));
    let scalars = Scalars {
        iteration: st.iteration,
        env_steps: st.env_steps,
        value_norm: st.value_norm.clone(),
        actor_adam_t: st.actor_adam.2,
        critic_adam_t: st.critic_adam.2,
    };
    let mut ck = Checkpoint {
        config: spec.model.clone(),
        actor: st.actor.clone(),
        critic: st.critic.clone(),
        extra,
        meta: serde_json::Value::Null,
    };
    ck.meta = serde_json::json!({
        "run_version": RUN_VERSION,
        "spec": spec,
        "state": scalars,
        "checksum": checksum_of(&ck),
    });
    ck
}

/// The run state of a `policy` checkpoint; `what` names the file in messages.
pub fn from_checkpoint(mut ck: Checkpoint, what: &str) -> Result<(RunSpec, RunState), String> {
    let bad = |m: String| format!("{what}: not a usable run checkpoint: {m}");
    let meta = &ck.meta;
    let ver =
        meta.get("run_version").and_then(|v| v.as_u64()).ok_or_else(|| bad("no run_version in its metadata".into()))?;
    if ver != RUN_VERSION as u64 {
        return Err(bad(format!("run state version {ver}, this build reads version {RUN_VERSION}")));
    }
    let spec: RunSpec =
        serde_json::from_value(meta.get("spec").cloned().unwrap_or_default()).map_err(|e| bad(format!("spec: {e}")))?;
    let sc: Scalars = serde_json::from_value(meta.get("state").cloned().unwrap_or_default())
        .map_err(|e| bad(format!("state: {e}")))?;
    let sum = meta.get("checksum").and_then(|v| v.as_str()).unwrap_or_default().to_string();
    if sum != checksum_of(&ck) {
        return Err(bad("checksum mismatch: the file is corrupt".into()));
    }
    if spec.model != ck.config {
        return Err(bad("the spec's model does not match the stored architecture".into()));
    }
    let mut take = |k: &str| ck.extra.remove(k).map(|t| t.data).ok_or_else(|| bad(format!("tensor extra.{k} missing")));
    let (am, av, cm, cv) =
        (take("actor.adam.m")?, take("actor.adam.v")?, take("critic.adam.m")?, take("critic.adam.v")?);
    let state = RunState {
        spec: None,
        iteration: sc.iteration,
        env_steps: sc.env_steps,
        actor: ck.actor,
        critic: ck.critic,
        actor_adam: (am, av, sc.actor_adam_t),
        critic_adam: (cm, cv, sc.critic_adam_t),
        value_norm: sc.value_norm,
    };
    Ok((spec, state))
}

/// Path of the checkpoint of `iteration` in run folder `out`.
pub fn path_for(out: &Path, iteration: u64) -> PathBuf {
    out.join("checkpoints").join(format!("iter-{iteration:06}.safetensors"))
}

/// Writes the checkpoint of `st` into run folder `out` (its spec read from `out/spec.json`).
pub fn save(out: &Path, st: &RunState) -> Result<(), TrainError> {
    let sp = out.join("spec.json");
    let spec: RunSpec = serde_json::from_str(
        &std::fs::read_to_string(&sp).map_err(|e| TrainError::Io(format!("{}: {e}", sp.display())))?,
    )
    .map_err(|e| TrainError::Io(format!("{}: {e}", sp.display())))?;
    policy::checkpoint::save(&path_for(out, st.iteration), &to_checkpoint(&spec, st))
        .map_err(|e| TrainError::Io(e.to_string()))
}

/// Loads a checkpoint file.
pub fn load(path: &Path) -> Result<RunState, String> {
    let ck = policy::checkpoint::load(path).map_err(|e| e.to_string())?;
    let (spec, mut st) = from_checkpoint(ck, &path.display().to_string())?;
    st.spec = Some(spec);
    Ok(st)
}

/// The newest checkpoint of run folder `out` that loads, skipping (and naming) broken ones.
/// `Ok(None)` only when the folder holds no checkpoint file at all; files that
/// all fail to load are an error (a run must not silently start over on top of them).
pub fn latest(out: &Path) -> Result<Option<PathBuf>, String> {
    let dir = out.join("checkpoints");
    if !dir.is_dir() {
        return Ok(None);
    }
    let found = policy::checkpoint::newest_that_loads(&dir, |p| load(p).map(|_| ()))
        .map_err(|e| format!("{}: {e}", dir.display()))?;
    if found.is_none() {
        let files = std::fs::read_dir(&dir)
            .map_err(|e| format!("{}: {e}", dir.display()))?
            .filter_map(|e| e.ok())
            .filter(|e| e.path().extension().is_some_and(|x| x == "safetensors"))
            .count();
        if files > 0 {
            return Err(format!(
                "{}: none of its {files} checkpoint files loads as a run checkpoint of this build (see the warnings \
                 above); move them away to start the run over, or train into a new --out",
                dir.display()
            ));
        }
    }
    Ok(found)
}

/// A checkpoint file, or a run folder's latest checkpoint that loads as a run
/// checkpoint (checksum included).
pub fn resolve(p: &Path) -> Result<PathBuf, String> {
    if p.is_dir() {
        latest(p)?.ok_or_else(|| format!("{}: no usable checkpoint in this run folder", p.display()))
    } else {
        policy::checkpoint::resolve(p).map_err(|e| e.to_string())
    }
}

/// Loads the spec and the model of a checkpoint (for evaluation).
pub fn load_model(path: &Path) -> Result<(RunSpec, Model), String> {
    let st = load(path)?;
    let spec = st.spec.clone().expect("load sets the spec");
    let model = Model::from_params(spec.model.clone(), spec.source, st.actor, st.critic)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((spec, model))
}

/// [`load_model`] from the bytes of a checkpoint file; `what` names it in messages.
pub fn load_model_bytes(bytes: &[u8], what: &str) -> Result<(RunSpec, Model), String> {
    let ck = policy::checkpoint::from_bytes(bytes).map_err(|e| format!("{what}: {e}"))?;
    let (spec, st) = from_checkpoint(ck, what)?;
    let model =
        Model::from_params(spec.model.clone(), spec.source, st.actor, st.critic).map_err(|e| format!("{what}: {e}"))?;
    Ok((spec, model))
}
