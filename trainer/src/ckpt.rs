//! Run checkpoints: one safetensors file per checkpoint holding the actor
//! and critic weights (tensors `actor`, `critic`, readable by any
//! safetensors tool) plus everything a bit-for-bit resume needs (Adam moments,
//! value-normaliser state, iteration), the run's spec as JSON metadata, a
//! format version, and a checksum of the tensor bytes.
//!
//! Files are written to a temporary name and renamed, so a kill at any
//! moment leaves every earlier checkpoint intact.

use crate::config::TrainConfig;
use crate::model::Model;
use crate::ppo::Learner;
use crate::run::{write_atomic, RunSpec, TrainError};
use crate::valuenorm::ValueNorm;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Value of the `format` metadata key.
pub const FORMAT: &str = "informarl-run-checkpoint";
/// Version of this layout; bumped on any incompatible change.
pub const FORMAT_VERSION: u32 = 1;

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
    /// The run's spec.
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
    /// Snapshot of a run in progress (the spec is added by [`save`]'s caller through `spec.json`; see [`save_with_spec`]).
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
        let model = Model::from_params(spec.model.clone(), spec.source, self.actor, self.critic).map_err(TrainError::Invalid)?;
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
        return Err(TrainError::Invalid(format!("checkpoint: the {which}'s optimiser state has {} entries, the network {}", m.len(), adam.m.len())));
    }
    adam.m = m;
    adam.v = v;
    adam.t = t;
    Ok(())
}

/// FNV-1a over the tensor bytes, in name order.
fn checksum(parts: &[(&str, &[f32])]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, data) in parts {
        for b in name.bytes().chain(bytemuck_bytes(data).iter().copied()) {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

fn bytemuck_bytes(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and any byte pattern is a valid u8.
    unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, std::mem::size_of_val(v)) }
}

fn to_f32(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// Path of the checkpoint of `iteration` in run folder `out`.
pub fn path_for(out: &Path, iteration: u64) -> PathBuf {
    out.join("checkpoints").join(format!("iter-{iteration:06}.safetensors"))
}

/// Serialises a state (with its spec) to bytes.
pub fn to_bytes(spec: &RunSpec, st: &RunState) -> Result<Vec<u8>, String> {
    let names: [(&str, &[f32]); 6] = [
        ("actor", &st.actor),
        ("actor.adam.m", &st.actor_adam.0),
        ("actor.adam.v", &st.actor_adam.1),
        ("critic", &st.critic),
        ("critic.adam.m", &st.critic_adam.0),
        ("critic.adam.v", &st.critic_adam.1),
    ];
    let scalars = Scalars {
        iteration: st.iteration,
        env_steps: st.env_steps,
        value_norm: st.value_norm.clone(),
        actor_adam_t: st.actor_adam.2,
        critic_adam_t: st.critic_adam.2,
    };
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
    meta.insert("spec".to_string(), serde_json::to_string(spec).unwrap());
    meta.insert("model_config".to_string(), serde_json::to_string(&spec.model).unwrap());
    meta.insert("state".to_string(), serde_json::to_string(&scalars).unwrap());
    meta.insert("checksum".to_string(), checksum(&names));
    let views: Vec<(String, TensorView)> = names
        .iter()
        .map(|(n, d)| (n.to_string(), TensorView::new(Dtype::F32, vec![d.len()], bytemuck_bytes(d)).expect("shape matches data")))
        .collect();
    safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// Parses checkpoint bytes; every failure is a message naming what is wrong.
pub fn from_bytes(bytes: &[u8], what: &str) -> Result<(RunSpec, RunState), String> {
    let bad = |m: String| format!("{what}: not a usable checkpoint: {m}");
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(format!("{e}")))?;
    let (_, md) = SafeTensors::read_metadata(bytes).map_err(|e| bad(format!("{e}")))?;
    let meta = md.metadata().clone().ok_or_else(|| bad("no metadata".into()))?;
    let get = |k: &str| meta.get(k).cloned().ok_or_else(|| bad(format!("metadata key {k:?} missing")));
    if get("format")? != FORMAT {
        return Err(bad(format!("format is {:?}, expected {FORMAT:?}", get("format")?)));
    }
    let ver: u32 = get("format_version")?.parse().map_err(|_| bad("format_version is not a number".into()))?;
    if ver != FORMAT_VERSION {
        return Err(bad(format!("format version {ver}, this build reads version {FORMAT_VERSION}")));
    }
    let spec: RunSpec = serde_json::from_str(&get("spec")?).map_err(|e| bad(format!("spec: {e}")))?;
    let sc: Scalars = serde_json::from_str(&get("state")?).map_err(|e| bad(format!("state: {e}")))?;
    let t = |n: &str| -> Result<Vec<f32>, String> {
        let v = st.tensor(n).map_err(|e| bad(format!("tensor {n:?}: {e}")))?;
        if v.dtype() != Dtype::F32 {
            return Err(bad(format!("tensor {n:?} is not f32")));
        }
        Ok(to_f32(v.data()))
    };
    let actor = t("actor")?;
    let (am, av) = (t("actor.adam.m")?, t("actor.adam.v")?);
    let critic = t("critic")?;
    let (cm, cv) = (t("critic.adam.m")?, t("critic.adam.v")?);
    let sum = checksum(&[("actor", &actor), ("actor.adam.m", &am), ("actor.adam.v", &av), ("critic", &critic), ("critic.adam.m", &cm), ("critic.adam.v", &cv)]);
    if sum != get("checksum")? {
        return Err(bad("checksum mismatch: the file is corrupt".into()));
    }
    let state = RunState {
        spec: None,
        iteration: sc.iteration,
        env_steps: sc.env_steps,
        actor,
        critic,
        actor_adam: (am, av, sc.actor_adam_t),
        critic_adam: (cm, cv, sc.critic_adam_t),
        value_norm: sc.value_norm,
    };
    Ok((spec, state))
}

/// Writes the checkpoint of `st` into run folder `out` (its spec read from `out/spec.json`).
pub fn save(out: &Path, st: &RunState) -> Result<(), TrainError> {
    let sp = out.join("spec.json");
    let spec: RunSpec = serde_json::from_str(&std::fs::read_to_string(&sp).map_err(|e| TrainError::Io(format!("{}: {e}", sp.display())))?)
        .map_err(|e| TrainError::Io(format!("{}: {e}", sp.display())))?;
    let bytes = to_bytes(&spec, st).map_err(TrainError::Io)?;
    write_atomic(&path_for(out, st.iteration), &bytes)
}

/// Loads a checkpoint file.
pub fn load(path: &Path) -> Result<RunState, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (spec, mut st) = from_bytes(&bytes, &path.display().to_string())?;
    st.spec = Some(spec);
    Ok(st)
}

/// The newest checkpoint of run folder `out` that loads, skipping (and naming) broken ones.
pub fn latest(out: &Path) -> Result<Option<PathBuf>, String> {
    let dir = out.join("checkpoints");
    let Ok(rd) = std::fs::read_dir(&dir) else { return Ok(None) };
    let mut files: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "safetensors")).collect();
    files.sort();
    while let Some(p) = files.pop() {
        match load(&p) {
            Ok(_) => return Ok(Some(p)),
            Err(e) => eprintln!("warning: skipping {e}"),
        }
    }
    Ok(None)
}

/// A checkpoint file, or a run folder's latest checkpoint.
pub fn resolve(p: &Path) -> Result<PathBuf, String> {
    if p.is_dir() {
        latest(p)?.ok_or_else(|| format!("{}: no usable checkpoint in this run folder", p.display()))
    } else if p.exists() {
        Ok(p.to_path_buf())
    } else {
        Err(format!("{}: no such checkpoint file or run folder", p.display()))
    }
}

/// Loads the spec and the model of a checkpoint (for evaluation).
pub fn load_model(path: &Path) -> Result<(RunSpec, Model), String> {
    let st = load(path)?;
    let spec = st.spec.clone().expect("load sets the spec");
    let model = Model::from_params(spec.model.clone(), spec.source, st.actor, st.critic).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((spec, model))
}
