//! Checkpoints of the off-policy runs: `checkpoints/iter-NNNNNN.offpolicy`, one
//! file holding the spec, the counters, every network's online and target
//! parameters and Adam state, and the replay buffer of transitions or of whole
//! episodes (a bit-for-bit resume
//! needs all of it).
//!
//! Layout: the line `INFORMARL-OFFPOLICY 1`, a little-endian u64 header length,
//! the JSON header (spec, counters, tensor names and lengths, FNV-1a checksum
//! of the data), then the tensors' f32 values, little-endian, in header order.
//! Written to a temporary name and renamed.

use super::nets::Stack;
use super::{Nets, OffPolicy};
use crate::run::{RunSpec, TrainError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

const MAGIC: &[u8] = b"INFORMARL-OFFPOLICY 1\n";
/// File extension of off-policy checkpoints.
pub const EXT: &str = "offpolicy";

#[derive(Serialize, Deserialize)]
struct Header {
    spec: RunSpec,
    iteration: u64,
    env_steps: u64,
    updates: u64,
    last_hard: u64,
    buffer_len: usize,
    buffer_head: usize,
    episodes_len: usize,
    episodes_head: usize,
    adam_t: Vec<(String, u64)>,
    tensors: Vec<(String, usize)>,
    checksum: String,
}

fn fnv(data: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in data {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn stacks(me: &OffPolicy) -> Vec<(&'static str, &Stack)> {
    match &me.nets {
        Nets::Ddpg(d) => vec![("actor", &d.actor), ("critic", &d.critic)],
        Nets::Qmix(q) => vec![("q", &q.q)],
    }
}

/// Path of the checkpoint of `iteration` in run folder `out`.
pub fn path_for(out: &Path, iteration: u64) -> PathBuf {
    out.join("checkpoints").join(format!("iter-{iteration:06}.{EXT}"))
}

/// Writes the checkpoint of `me` at `iteration` into run folder `out`.
pub fn save(out: &Path, me: &OffPolicy, iteration: u64) -> Result<(), TrainError> {
    let mut tensors: Vec<(String, Vec<f32>)> = Vec::new();
    let mut adam_t = Vec::new();
    let mut add_net = |name: &str, params: &[f32], target: &[f32], m: &[f32], v: &[f32], t: u64| {
        tensors.push((format!("{name}.params"), params.to_vec()));
        tensors.push((format!("{name}.target"), target.to_vec()));
        tensors.push((format!("{name}.adam.m"), m.to_vec()));
        tensors.push((format!("{name}.adam.v"), v.to_vec()));
        adam_t.push((name.to_string(), t));
    };
    for (name, s) in stacks(me) {
        add_net(name, &s.params, &s.target, &s.adam.m, &s.adam.v, s.adam.t);
    }
    if let Nets::Qmix(q) = &me.nets {
        if let Some(m) = &q.mixer {
            add_net("mixer", &m.params, &m.target, &m.adam.m, &m.adam.v, m.adam.t);
        }
    }
    let b = &me.buffer;
    tensors.push(("buffer.obs".into(), b.obs.clone()));
    tensors.push(("buffer.next_obs".into(), b.next_obs.clone()));
    tensors.push(("buffer.actions".into(), b.actions.iter().map(|&a| a as f32).collect()));
    tensors.push(("buffer.rewards".into(), b.rewards.clone()));
    tensors.push(("buffer.dones".into(), b.dones.clone()));
    if let Some(e) = &me.episodes {
        tensors.push(("episodes.obs".into(), e.obs.clone()));
        tensors.push(("episodes.actions".into(), e.actions.iter().map(|&a| a as f32).collect()));
        tensors.push(("episodes.rewards".into(), e.rewards.clone()));
        tensors.push(("episodes.dones".into(), e.dones.clone()));
    }
    let mut data = Vec::new();
    for (_, t) in &tensors {
        for x in t {
            data.extend_from_slice(&x.to_le_bytes());
        }
    }
    let header = Header {
        spec: me.spec.clone(),
        iteration,
        env_steps: me.env_steps,
        updates: me.updates,
        last_hard: me.last_hard,
        buffer_len: b.len,
        buffer_head: b.head,
        episodes_len: me.episodes.as_ref().map_or(0, |e| e.len),
        episodes_head: me.episodes.as_ref().map_or(0, |e| e.head),
        adam_t,
        tensors: tensors.iter().map(|(n, t)| (n.clone(), t.len())).collect(),
        checksum: fnv(&data),
    };
    let hj = serde_json::to_vec(&header).expect("header serialises");
    let mut bytes = Vec::with_capacity(MAGIC.len() + 8 + hj.len() + data.len());
    bytes.extend_from_slice(MAGIC);
    bytes.extend_from_slice(&(hj.len() as u64).to_le_bytes());
    bytes.extend_from_slice(&hj);
    bytes.extend_from_slice(&data);
    crate::run::write_atomic(&path_for(out, iteration), &bytes)?;
    prune(out, KEEP_CHECKPOINTS);
    Ok(())
}

/// Off-policy checkpoints kept in a run folder: each holds the whole replay buffer
/// (about 250 MB for MADDPG's 500k transitions with 3 agents), so a 2M-step run that
/// kept all 63 filled 13 GB. The newest two stay (the older one in case the newest
/// does not load).
pub const KEEP_CHECKPOINTS: usize = 2;

/// Removes all but the newest `keep` off-policy checkpoints of run folder `out`
/// (best effort: a file that cannot be removed stays).
fn prune(out: &Path, keep: usize) {
    let files = checkpoint_files(out);
    let n = files.len();
    for f in files.into_iter().take(n.saturating_sub(keep)) {
        let _ = std::fs::remove_file(f);
    }
}

/// Loads a checkpoint: its spec, the run state, and the iteration it was written at.
pub fn load(path: &Path) -> Result<(RunSpec, OffPolicy, u64), String> {
    let what = path.display().to_string();
    let bad = |m: &str| format!("{what}: not a usable off-policy checkpoint: {m}");
    let bytes = std::fs::read(path).map_err(|e| format!("{what}: {e}"))?;
    if !bytes.starts_with(MAGIC) || bytes.len() < MAGIC.len() + 8 {
        return Err(bad("wrong magic line"));
    }
    let hl = u64::from_le_bytes(bytes[MAGIC.len()..MAGIC.len() + 8].try_into().unwrap()) as usize;
    let h0 = MAGIC.len() + 8;
    if bytes.len() < h0 + hl {
        return Err(bad("truncated header"));
    }
    let header: Header = serde_json::from_slice(&bytes[h0..h0 + hl]).map_err(|e| bad(&e.to_string()))?;
    let data = &bytes[h0 + hl..];
    if data.len() != header.tensors.iter().map(|t| t.1 * 4).sum::<usize>() {
        return Err(bad("data length does not match the header (truncated?)"));
    }
    if fnv(data) != header.checksum {
        return Err(bad("checksum mismatch: the file is corrupt"));
    }
    let mut map = std::collections::HashMap::new();
    let mut off = 0;
    for (name, len) in &header.tensors {
        let v: Vec<f32> =
            data[off..off + len * 4].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        off += len * 4;
        map.insert(name.clone(), v);
    }
    let mut me = OffPolicy::new(&header.spec).map_err(|e| bad(&e))?;
    let mut take = |k: &str, len: Option<usize>| -> Result<Vec<f32>, String> {
        let v = map.remove(k).ok_or_else(|| bad(&format!("tensor {k} missing")))?;
        if let Some(l) = len {
            if v.len() != l {
                return Err(bad(&format!("tensor {k}: {} values, the architecture has {l}", v.len())));
            }
        }
        Ok(v)
    };
    let adam_t = |name: &str| header.adam_t.iter().find(|(n, _)| n == name).map(|x| x.1).unwrap_or(0);
    let mut fill = |name: &str, params: &mut Vec<f32>, target: &mut Vec<f32>, m: &mut Vec<f32>, v: &mut Vec<f32>| {
        let l = Some(params.len());
        *params = take(&format!("{name}.params"), l)?;
        *target = take(&format!("{name}.target"), l)?;
        *m = take(&format!("{name}.adam.m"), l)?;
        *v = take(&format!("{name}.adam.v"), l)?;
        Ok::<(), String>(())
    };
    match &mut me.nets {
        Nets::Ddpg(d) => {
            for (name, s) in [("actor", &mut d.actor), ("critic", &mut d.critic)] {
                fill(name, &mut s.params, &mut s.target, &mut s.adam.m, &mut s.adam.v)?;
                s.adam.t = adam_t(name);
            }
        }
        Nets::Qmix(q) => {
            let s = &mut q.q;
            fill("q", &mut s.params, &mut s.target, &mut s.adam.m, &mut s.adam.v)?;
            s.adam.t = adam_t("q");
            if let Some(m) = &mut q.mixer {
                fill("mixer", &mut m.params, &mut m.target, &mut m.adam.m, &mut m.adam.v)?;
                m.adam.t = adam_t("mixer");
            }
        }
    }
    let b = &mut me.buffer;
    b.obs = take("buffer.obs", None)?;
    b.next_obs = take("buffer.next_obs", None)?;
    b.actions = take("buffer.actions", None)?.into_iter().map(|a| a as u8).collect();
    b.rewards = take("buffer.rewards", None)?;
    b.dones = take("buffer.dones", None)?;
    b.len = header.buffer_len;
    b.head = header.buffer_head;
    if b.rewards.len() != b.len || b.obs.len() != b.len * b.n * b.od {
        return Err(bad("buffer sizes do not match its length"));
    }
    if let Some(e) = &mut me.episodes {
        e.obs = take("episodes.obs", None)?;
        e.actions = take("episodes.actions", None)?.into_iter().map(|a| a as u8).collect();
        e.rewards = take("episodes.rewards", None)?;
        e.dones = take("episodes.dones", None)?;
        e.len = header.episodes_len;
        e.head = header.episodes_head;
        if e.rewards.len() != e.len * e.t || e.obs.len() != e.len * (e.t + 1) * e.n * e.od {
            return Err(bad("episode buffer sizes do not match its length"));
        }
    }
    me.env_steps = header.env_steps;
    me.updates = header.updates;
    me.last_hard = header.last_hard;
    Ok((header.spec, me, header.iteration))
}

/// The newest checkpoint of run folder `out` that loads (broken ones are named and skipped).
pub fn latest(out: &Path) -> Result<Option<PathBuf>, String> {
    let dir = out.join("checkpoints");
    let files = checkpoint_files(out);
    let count = files.len();
    for p in files.into_iter().rev() {
        match load(&p) {
            Ok(_) => return Ok(Some(p)),
            Err(e) => eprintln!("warning: skipping {e}"),
        }
    }
    if count > 0 {
        return Err(format!("{}: none of its {count} off-policy checkpoints loads", dir.display()));
    }
    Ok(None)
}

/// The off-policy checkpoint files of run folder `out`, oldest first (none when it
/// has no `checkpoints/` folder).
fn checkpoint_files(out: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(out.join("checkpoints")) else { return Vec::new() };
    let mut files: Vec<PathBuf> =
        rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == EXT)).collect();
    files.sort();
    files
}

/// Whether `p` is an off-policy checkpoint file or a run folder holding them.
pub fn is_offpolicy(p: &Path) -> bool {
    if p.is_dir() {
        !checkpoint_files(p).is_empty()
    } else {
        p.extension().is_some_and(|x| x == EXT)
    }
}

/// A checkpoint file, or a run folder's newest loadable checkpoint.
pub fn resolve(p: &Path) -> Result<PathBuf, String> {
    if p.is_dir() {
        latest(p)?.ok_or_else(|| format!("{}: no off-policy checkpoint in this run folder", p.display()))
    } else {
        Ok(p.to_path_buf())
    }
}
