//! Save and load a whole model (actor + critic + [`ModelConfig`] + extra named tensors
//! and JSON metadata) as a safetensors file, which Python reads with
//! `safetensors.numpy.load_file` / `safe_open(..).metadata()`.
//!
//! Tensor names: `actor.<layout name>`, `critic.<layout name>` (PyTorch-like names,
//! weights `[out, in]`), `extra.<name>` for what the trainer adds (Adam moments, ...).
//! The safetensors metadata holds `format`, `format_version`, `config` (JSON) and `meta`
//! (JSON). Loading checks the format version and that every tensor of the architecture
//! the config describes is present with the right shape; anything else is an `Err`.

use crate::config::ModelConfig;
use crate::model::{Actor, Critic};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

/// Value of the `format` metadata key.
pub const FORMAT: &str = "informarl-policy";
/// Version of the layout of this file format; bumped on incompatible changes.
pub const FORMAT_VERSION: u32 = 1;

/// One extra tensor: shape and row-major data.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Shape (product = `data.len()`).
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

impl Tensor {
    /// A 1-D tensor.
    pub fn vector(data: Vec<f32>) -> Self {
        Tensor { shape: vec![data.len()], data }
    }
}

/// Everything one checkpoint file holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Architecture of actor and critic.
    pub config: ModelConfig,
    /// Actor parameters, layout `Actor::new(&config).layout()`.
    pub actor: Vec<f32>,
    /// Critic parameters, layout `Critic::new(&config).layout()`.
    pub critic: Vec<f32>,
    /// Extra named tensors (Adam state, value normaliser, ...).
    pub extra: BTreeMap<String, Tensor>,
    /// Free-form JSON metadata (iteration counter, training config, ...).
    pub meta: serde_json::Value,
}

/// Why a checkpoint could not be saved or loaded.
#[derive(Debug)]
pub enum CheckpointError {
    /// Reading or writing the file failed.
    Io(PathBuf, std::io::Error),
    /// The file is not a valid checkpoint of this format / architecture.
    Invalid(PathBuf, String),
}

impl fmt::Display for CheckpointError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CheckpointError::Io(p, e) => write!(f, "checkpoint {}: {e}", p.display()),
            CheckpointError::Invalid(p, e) => write!(f, "checkpoint {}: {e}", p.display()),
        }
    }
}

impl std::error::Error for CheckpointError {}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `ck` to `path` (atomically: a temporary file in the same folder, then a rename).
pub fn save(path: &Path, ck: &Checkpoint) -> Result<(), CheckpointError> {
    let bad = |m: String| CheckpointError::Invalid(path.to_path_buf(), m);
    ck.config.validate().map_err(|e| bad(format!("config: {e}")))?;
    let (actor, critic) = (Actor::new(&ck.config), Critic::new(&ck.config));
    if ck.actor.len() != actor.num_params() || ck.critic.len() != critic.num_params() {
        return Err(bad(format!(
            "parameter counts {} / {} do not match the config's architecture ({} / {})",
            ck.actor.len(),
            ck.critic.len(),
            actor.num_params(),
            critic.num_params()
        )));
    }
    let mut named: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (prefix, layout, params) in [("actor.", actor.layout(), &ck.actor), ("critic.", critic.layout(), &ck.critic)] {
        for e in layout.entries() {
            named.push((format!("{prefix}{}", e.name), e.shape.clone(), le_bytes(&params[e.range()])));
        }
    }
    for (name, t) in &ck.extra {
        if t.shape.iter().product::<usize>() != t.data.len() {
            return Err(bad(format!(
                "extra tensor {name}: shape {:?} does not match {} values",
                t.shape,
                t.data.len()
            )));
        }
        named.push((format!("extra.{name}"), t.shape.clone(), le_bytes(&t.data)));
    }
    let mut views = Vec::with_capacity(named.len());
    for (name, shape, bytes) in &named {
        let v = TensorView::new(Dtype::F32, shape.clone(), bytes).map_err(|e| bad(format!("tensor {name}: {e}")))?;
        views.push((name.clone(), v));
    }
    let mut md = HashMap::new();
    md.insert("format".to_string(), FORMAT.to_string());
    md.insert("format_version".to_string(), FORMAT_VERSION.to_string());
    md.insert("config".to_string(), serde_json::to_string(&ck.config).map_err(|e| bad(e.to_string()))?);
    md.insert("meta".to_string(), ck.meta.to_string());
    let bytes = safetensors::tensor::serialize(views, Some(md)).map_err(|e| bad(e.to_string()))?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, &bytes).map_err(|e| CheckpointError::Io(tmp.clone(), e))?;
    std::fs::rename(&tmp, path).map_err(|e| CheckpointError::Io(path.to_path_buf(), e))
}

/// Reads a checkpoint written by [`save`]; checks the format version and the architecture.
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|e| CheckpointError::Io(path.to_path_buf(), e))?;
    from_bytes(&bytes).map_err(|m| CheckpointError::Invalid(path.to_path_buf(), m))
}

/// [`load`], then checks that the stored architecture is `expected`.
pub fn load_expecting(path: &Path, expected: &ModelConfig) -> Result<Checkpoint, CheckpointError> {
    let ck = load(path)?;
    if &ck.config != expected {
        return Err(CheckpointError::Invalid(
            path.to_path_buf(),
            format!(
                "architecture mismatch: file has {}, expected {}",
                serde_json::to_string(&ck.config).unwrap_or_default(),
                serde_json::to_string(expected).unwrap_or_default()
            ),
        ));
    }
    Ok(ck)
}

fn tensor_f32(st: &SafeTensors<'_>, name: &str, shape: Option<&[usize]>) -> Result<(Vec<usize>, Vec<f32>), String> {
    let t = st.tensor(name).map_err(|_| format!("missing tensor {name}"))?;
    if t.dtype() != Dtype::F32 {
        return Err(format!("tensor {name}: dtype {:?}, expected F32", t.dtype()));
    }
    if let Some(s) = shape {
        if t.shape() != s {
            return Err(format!("tensor {name}: shape {:?}, expected {s:?}", t.shape()));
        }
    }
    let data = t.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok((t.shape().to_vec(), data))
}

/// Parses a checkpoint from the bytes of a file.
pub fn from_bytes(bytes: &[u8]) -> Result<Checkpoint, String> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    let md = header.metadata().clone().ok_or("no metadata: not a policy checkpoint")?;
    let get = |k: &str| md.get(k).ok_or_else(|| format!("metadata key '{k}' missing"));
    if get("format")? != FORMAT {
        return Err(format!("metadata 'format' is '{}', expected '{FORMAT}'", get("format")?));
    }
    let version: u32 =
        get("format_version")?.parse().map_err(|_| "metadata 'format_version' is not a number".to_string())?;
    if version != FORMAT_VERSION {
        return Err(format!("format version {version}, this build reads {FORMAT_VERSION}"));
    }
    let config: ModelConfig = serde_json::from_str(get("config")?).map_err(|e| format!("metadata 'config': {e}"))?;
    config.validate().map_err(|e| format!("metadata 'config': {e}"))?;
    let meta: serde_json::Value = serde_json::from_str(get("meta")?).map_err(|e| format!("metadata 'meta': {e}"))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| format!("corrupt tensor data: {e}"))?;
    let (actor_m, critic_m) = (Actor::new(&config), Critic::new(&config));
    let mut expected = 0;
    let mut read = |prefix: &str, layout: &crate::layout::ParamLayout| -> Result<Vec<f32>, String> {
        let mut p = vec![0.0; layout.len()];
        for e in layout.entries() {
            let (_, d) = tensor_f32(&st, &format!("{prefix}{}", e.name), Some(&e.shape))?;
            p[e.range()].copy_from_slice(&d);
            expected += 1;
        }
        Ok(p)
    };
    let actor = read("actor.", actor_m.layout())?;
    let critic = read("critic.", critic_m.layout())?;
    let mut extra = BTreeMap::new();
    for name in st.names() {
        if let Some(short) = name.strip_prefix("extra.") {
            let (shape, data) = tensor_f32(&st, name, None)?;
            extra.insert(short.to_string(), Tensor { shape, data });
        } else if !(name.starts_with("actor.") || name.starts_with("critic.")) {
            return Err(format!("unexpected tensor {name}"));
        }
    }
    if st.len() != expected + extra.len() {
        return Err(format!(
            "{} model tensors in the file, the config's architecture has {expected}: architecture mismatch",
            st.len() - extra.len()
        ));
    }
    if let Some(k) = actor.iter().chain(&critic).position(|v| !v.is_finite()) {
        return Err(format!("parameter {k} is not finite"));
    }
    Ok(Checkpoint { config, actor, critic, extra, meta })
}

/// A checkpoint file as given, or for a folder the newest `*.safetensors` (by name) in
/// it or in its `checkpoints/` subfolder that loads; broken files are skipped with a
/// warning on stderr, so a run folder whose last write was interrupted still resolves.
pub fn resolve(path: &Path) -> Result<PathBuf, CheckpointError> {
    if !path.is_dir() {
        if path.exists() {
            return Ok(path.to_path_buf());
        }
        return Err(CheckpointError::Invalid(path.to_path_buf(), "no such checkpoint file or run folder".into()));
    }
    let sub = path.join("checkpoints");
    let dir = if sub.is_dir() { sub } else { path.to_path_buf() };
    newest_that_loads(&dir, |p| load(p).map(|_| ()).map_err(|e| e.to_string()))
        .map_err(|e| CheckpointError::Io(dir.clone(), e))?
        .ok_or_else(|| CheckpointError::Invalid(path.to_path_buf(), "no usable checkpoint in this folder".into()))
}

/// The newest `*.safetensors` (by name) in `dir` for which `check` succeeds;
/// the others are skipped with a warning on stderr (the first three by name, then a
/// count). `Ok(None)` when none passes.
pub fn newest_that_loads(
    dir: &Path,
    check: impl Fn(&Path) -> Result<(), String>,
) -> Result<Option<PathBuf>, std::io::Error> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    // A whole folder from another build fails file after file for one reason:
    // name the first few, count the rest.
    const NAMED: usize = 3;
    let mut skipped = 0usize;
    let more = |skipped: usize| {
        if skipped > NAMED {
            eprintln!("warning: skipped {} more checkpoint files in {}", skipped - NAMED, dir.display());
        }
    };
    while let Some(p) = files.pop() {
        match check(&p) {
            Ok(()) => {
                more(skipped);
                return Ok(Some(p));
            }
            Err(e) => {
                skipped += 1;
                if skipped <= NAMED {
                    eprintln!("warning: skipping {e}");
                }
            }
        }
    }
    more(skipped);
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{EntityState0, ModelKind};
    use rand::SeedableRng;

    fn sample(cfg: ModelConfig) -> Checkpoint {
        let (a, c) = (Actor::new(&cfg), Critic::new(&cfg));
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(80);
        let (mut pa, mut pc) = (vec![0.0; a.num_params()], vec![0.0; c.num_params()]);
        a.init(&mut pa, &mut rng);
        c.init(&mut pc, &mut rng);
        let mut extra = BTreeMap::new();
        extra.insert("adam.actor.m".to_string(), Tensor::vector(vec![0.5; a.num_params()]));
        extra.insert("value_norm".to_string(), Tensor { shape: vec![2, 2], data: vec![1.0, 2.0, 3.0, 4.0] });
        Checkpoint { config: cfg, actor: pa, critic: pc, extra, meta: serde_json::json!({"iteration": 12}) }
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("policy-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn save_then_load_round_trips() {
        for cfg in [
            ModelConfig::default(),
            ModelConfig::mlp(18, 3),
            ModelConfig { entity_state0: EntityState0::PerType, ..Default::default() },
        ] {
            let ck = sample(cfg);
            let p = tmp("round.safetensors");
            save(&p, &ck).unwrap();
            let back = load_expecting(&p, &ck.config).unwrap();
            assert_eq!(back, ck);
        }
    }

    #[test]
    fn mismatched_or_corrupt_files_are_errors() {
        let ck = sample(ModelConfig::default());
        let p = tmp("bad.safetensors");
        save(&p, &ck).unwrap();
        // another architecture expected
        let other = ModelConfig { gnn_layers: 3, ..Default::default() };
        let e = load_expecting(&p, &other).unwrap_err().to_string();
        assert!(e.contains("architecture mismatch"), "{e}");
        // truncated file
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("corrupt") || e.contains("safetensors"), "{e}");
        // garbage
        std::fs::write(&p, b"hello").unwrap();
        assert!(load(&p).is_err());
        // missing file
        assert!(matches!(load(&tmp("nope.safetensors")), Err(CheckpointError::Io(..))));
        // a config whose tensors are not in the file: rewrite the metadata's config
        let mut ck2 = ck.clone();
        ck2.config.kind = ModelKind::Mlp { obs_dim: 6, agents: 3 };
        assert!(save(&p, &ck2).unwrap_err().to_string().contains("parameter counts"));
    }

    #[test]
    fn a_future_format_version_is_refused() {
        let ck = sample(ModelConfig::default());
        let p = tmp("version.safetensors");
        save(&p, &ck).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        // patch the version digit inside the JSON header (same length keeps offsets valid)
        let hay = String::from_utf8_lossy(&bytes[8..]).to_string();
        let at = hay.find("\"format_version\":\"1\"").expect("version in header") + 8 + "\"format_version\":\"".len();
        let mut bytes = bytes;
        bytes[at] = b'9';
        std::fs::write(&p, &bytes).unwrap();
        let e = load(&p).unwrap_err().to_string();
        assert!(e.contains("format version 9"), "{e}");
    }
}
