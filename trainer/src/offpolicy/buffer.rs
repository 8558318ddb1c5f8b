//! The replay buffer of the MLP variants: a ring of single-step transitions
//! (one per world per vector step), sampled uniformly with replacement.

use rand::Rng;

/// A ring buffer of `cap` transitions of `n` agents with `od`-wide observations.
#[derive(Clone, Debug, PartialEq)]
pub struct Buffer {
    /// Capacity in transitions.
    pub cap: usize,
    /// Agents.
    pub n: usize,
    /// Observation width of one agent.
    pub od: usize,
    /// Transitions stored (at most `cap`).
    pub len: usize,
    /// Next slot to write.
    pub head: usize,
    /// `[cap, N, od]` observations.
    pub obs: Vec<f32>,
    /// `[cap, N, od]` observations after the step.
    pub next_obs: Vec<f32>,
    /// `[cap, N]` actions taken.
    pub actions: Vec<u8>,
    /// `[cap]` team reward.
    pub rewards: Vec<f32>,
    /// `[cap]` the episode ended with this step (1) or not (0).
    pub dones: Vec<f32>,
}

/// A sampled minibatch (owned, reused between updates).
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Samples.
    pub b: usize,
    /// `[B, N, od]`.
    pub obs: Vec<f32>,
    /// `[B, N, od]`.
    pub next_obs: Vec<f32>,
    /// `[B, N]`.
    pub actions: Vec<u8>,
    /// `[B]` rewards, normalised by the buffer's mean and standard deviation.
    pub rewards: Vec<f32>,
    /// `[B]` terminal flags.
    pub dones: Vec<bool>,
}

impl Buffer {
    /// An empty buffer (storage grows as transitions arrive).
    pub fn new(cap: usize, n: usize, od: usize) -> Self {
        Buffer {
            cap,
            n,
            od,
            len: 0,
            head: 0,
            obs: Vec::new(),
            next_obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
        }
    }

    /// Stores one transition.
    pub fn push(&mut self, obs: &[f32], actions: &[u8], reward: f32, next_obs: &[f32], done: bool) {
        let w = self.n * self.od;
        debug_assert!(obs.len() == w && next_obs.len() == w && actions.len() == self.n);
        if self.obs.len() < self.cap * w && self.head == self.len {
            self.obs.extend_from_slice(obs);
            self.next_obs.extend_from_slice(next_obs);
            self.actions.extend_from_slice(actions);
            self.rewards.push(reward);
            self.dones.push(if done { 1.0 } else { 0.0 });
        } else {
            let h = self.head;
            self.obs[h * w..(h + 1) * w].copy_from_slice(obs);
            self.next_obs[h * w..(h + 1) * w].copy_from_slice(next_obs);
            self.actions[h * self.n..(h + 1) * self.n].copy_from_slice(actions);
            self.rewards[h] = reward;
            self.dones[h] = if done { 1.0 } else { 0.0 };
        }
        self.head = (self.head + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }

    /// Mean and standard deviation (population, as numpy's `std`) of the stored rewards.
    pub fn reward_moments(&self) -> (f32, f32) {
        let r = &self.rewards[..self.len];
        let n = r.len().max(1) as f64;
        let mean = r.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = r.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        (mean as f32, var.sqrt() as f32)
    }

    /// Samples `b` transitions uniformly with replacement into `out`; rewards
    /// normalised as `(r - mean) / std` over the buffer when `normalise` (std below
    /// 1e-6: centred only).
    pub fn sample(&self, b: usize, normalise: bool, rng: &mut impl Rng, out: &mut Batch) {
        assert!(self.len > 0, "Buffer::sample: empty buffer");
        let w = self.n * self.od;
        let (mean, std) = if normalise { self.reward_moments() } else { (0.0, 1.0) };
        let inv = if std > 1e-6 { 1.0 / std } else { 1.0 };
        out.b = b;
        out.obs.clear();
        out.next_obs.clear();
        out.actions.clear();
        out.rewards.clear();
        out.dones.clear();
        for _ in 0..b {
            let k = rng.random_range(0..self.len);
            out.obs.extend_from_slice(&self.obs[k * w..(k + 1) * w]);
            out.next_obs.extend_from_slice(&self.next_obs[k * w..(k + 1) * w]);
            out.actions.extend_from_slice(&self.actions[k * self.n..(k + 1) * self.n]);
            out.rewards.push((self.rewards[k] - mean) * inv);
            out.dones.push(self.dones[k] != 0.0);
        }
    }
}

/// The replay buffer of the recurrent variants: a ring of whole episodes of `t`
/// steps (`t + 1` observations), sampled uniformly with replacement.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeBuffer {
    /// Capacity in episodes.
    pub cap: usize,
    /// Agents.
    pub n: usize,
    /// Observation width of one agent.
    pub od: usize,
    /// Steps per episode.
    pub t: usize,
    /// Episodes stored (at most `cap`).
    pub len: usize,
    /// Next slot to write.
    pub head: usize,
    /// `[cap, t + 1, N, od]` observations.
    pub obs: Vec<f32>,
    /// `[cap, t, N]` actions.
    pub actions: Vec<u8>,
    /// `[cap, t]` team rewards.
    pub rewards: Vec<f32>,
    /// `[cap, t]` terminal flags (1 or 0).
    pub dones: Vec<f32>,
}

/// A sampled minibatch of whole episodes, step-major for the networks.
#[derive(Clone, Debug, Default)]
pub struct SeqBatch {
    /// Episodes.
    pub b: usize,
    /// Steps.
    pub t: usize,
    /// `[t + 1, N, B, od]` observations (agent-major blocks per step).
    pub obs: Vec<f32>,
    /// `[t + 1, B, N, od]` observations (the centralised input per step and sample).
    pub state: Vec<f32>,
    /// `[t, B, N]` actions.
    pub actions: Vec<u8>,
    /// `[t, B]` normalised rewards.
    pub rewards: Vec<f32>,
    /// `[t, B]` terminal flags.
    pub dones: Vec<bool>,
}

impl EpisodeBuffer {
    /// An empty buffer.
    pub fn new(cap: usize, n: usize, od: usize, t: usize) -> Self {
        EpisodeBuffer {
            cap,
            n,
            od,
            t,
            len: 0,
            head: 0,
            obs: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            dones: Vec::new(),
        }
    }

    /// Stores one episode: `obs [t + 1, N, od]`, `actions [t, N]`, `rewards [t]`, `dones [t]`.
    pub fn push(&mut self, obs: &[f32], actions: &[u8], rewards: &[f32], dones: &[f32]) {
        let (wo, wa, t) = ((self.t + 1) * self.n * self.od, self.t * self.n, self.t);
        assert!(obs.len() == wo && actions.len() == wa && rewards.len() == t && dones.len() == t);
        if self.head == self.len && self.len < self.cap {
            self.obs.extend_from_slice(obs);
            self.actions.extend_from_slice(actions);
            self.rewards.extend_from_slice(rewards);
            self.dones.extend_from_slice(dones);
        } else {
            let h = self.head;
            self.obs[h * wo..(h + 1) * wo].copy_from_slice(obs);
            self.actions[h * wa..(h + 1) * wa].copy_from_slice(actions);
            self.rewards[h * t..(h + 1) * t].copy_from_slice(rewards);
            self.dones[h * t..(h + 1) * t].copy_from_slice(dones);
        }
        self.head = (self.head + 1) % self.cap;
        self.len = (self.len + 1).min(self.cap);
    }

    /// Samples `b` episodes uniformly with replacement; rewards normalised as the
    /// transition buffer's, over every stored step.
    pub fn sample(&self, b: usize, normalise: bool, rng: &mut impl Rng, out: &mut SeqBatch) {
        assert!(self.len > 0, "EpisodeBuffer::sample: empty buffer");
        let (n, od, t) = (self.n, self.od, self.t);
        let (mean, std) = if normalise {
            let r = &self.rewards[..self.len * t];
            let c = r.len() as f64;
            let m = r.iter().map(|&v| v as f64).sum::<f64>() / c;
            let v = r.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / c;
            (m as f32, v.sqrt() as f32)
        } else {
            (0.0, 1.0)
        };
        let inv = if std > 1e-6 { 1.0 / std } else { 1.0 };
        let picks: Vec<usize> = (0..b).map(|_| rng.random_range(0..self.len)).collect();
        out.b = b;
        out.t = t;
        out.obs.resize((t + 1) * n * b * od, 0.0);
        out.state.resize((t + 1) * b * n * od, 0.0);
        out.actions.resize(t * b * n, 0);
        out.rewards.resize(t * b, 0.0);
        out.dones.resize(t * b, false);
        let wo = (t + 1) * n * od;
        for (s, &e) in picks.iter().enumerate() {
            for tt in 0..=t {
                for i in 0..n {
                    let src = e * wo + (tt * n + i) * od;
                    let v = &self.obs[src..src + od];
                    out.obs[((tt * n + i) * b + s) * od..((tt * n + i) * b + s + 1) * od].copy_from_slice(v);
                    out.state[((tt * b + s) * n + i) * od..((tt * b + s) * n + i + 1) * od].copy_from_slice(v);
                }
            }
            for tt in 0..t {
                for i in 0..n {
                    out.actions[(tt * b + s) * n + i] = self.actions[e * t * n + tt * n + i];
                }
                out.rewards[tt * b + s] = (self.rewards[e * t + tt] - mean) * inv;
                out.dones[tt * b + s] = self.dones[e * t + tt] != 0.0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_ring_overwrites_the_oldest_and_normalises_rewards() {
        let mut b = Buffer::new(3, 1, 1);
        for k in 0..5 {
            b.push(&[k as f32], &[k as u8], k as f32, &[k as f32 + 0.5], k == 4);
        }
        assert_eq!((b.len, b.head), (3, 2));
        assert_eq!(b.rewards, vec![3.0, 4.0, 2.0]);
        let (m, s) = b.reward_moments();
        assert!((m - 3.0).abs() < 1e-6 && (s - (2.0f32 / 3.0).sqrt()).abs() < 1e-6);
        let mut out = Batch::default();
        b.sample(50, true, &mut rand_pcg::Pcg64Mcg::seed_from_u64(1), &mut out);
        for i in 0..50 {
            let k = out.obs[i];
            assert_eq!(out.next_obs[i], k + 0.5);
            assert!(((out.rewards[i] * s + m) - k).abs() < 1e-5);
            assert_eq!(out.dones[i], k == 4.0);
        }
    }
}
