//! The MADDPG and MATD3 update on one minibatch: centralised critics over all
//! observations and all one-hot actions, actors differentiated through the
//! critic by the straight-through Gumbel-softmax ([`policy::gumbel`]), twin Q
//! heads with the minimum in the target and a delayed actor for MATD3
//! ([`policy::qloss`]).

use super::buffer::{Batch, SeqBatch};
use super::nets::{Stack, StackCache};
use super::{uniform, OffPolicyConfig, TargetUpdate, SALT_TARGET_GUMBEL, SALT_UPDATE_GUMBEL};
use policy::gumbel::{gumbel, onehot_argmax, st_bwd, st_fwd};
use policy::qloss::{mse_heads, td_targets};
use shm_types::NUM_ACTIONS as A;

/// Networks of MADDPG / MATD3.
pub struct Ddpg {
    /// Actors `obs_i -> logits` (one shared, or one per agent).
    pub actor: Stack,
    /// Critics `[all obs, all one-hot actions] -> Q` (H heads: 1, or 2 for MATD3).
    pub critic: Stack,
    /// Agents.
    pub n: usize,
    /// Observation width.
    pub od: usize,
    scratch: Scratch,
}

#[derive(Default)]
struct Scratch {
    ca: StackCache,
    ct: StackCache,
    cc: StackCache,
    x: Vec<f32>,
    onehot: Vec<f32>,
    soft: Vec<f32>,
    hard: Vec<f32>,
    u: Vec<f32>,
    y: Vec<Vec<f32>>,
    dq: Vec<f32>,
    grads: Vec<f32>,
    dl: Vec<f32>,
}

/// What one update reports.
#[derive(Clone, Copy, Debug, Default)]
pub struct DdpgStats {
    /// Critic TD loss (summed over heads, mean over critics).
    pub critic_loss: f32,
    /// Actor loss `-Q` (when the actor was updated).
    pub actor_loss: Option<f32>,
    /// Mean online Q of the batch's actions (head 0).
    pub q_mean: f32,
    /// Largest critic gradient norm before clipping.
    pub critic_grad_norm: f32,
    /// Largest actor gradient norm before clipping.
    pub actor_grad_norm: Option<f32>,
}

/// Writes `x [B, N, od]` agent-major: `[N * B, od]`, block i = agent i's rows.
pub fn agent_major(obs: &[f32], n: usize, od: usize, out: &mut Vec<f32>) {
    let b = obs.len() / (n * od);
    out.resize(n * b * od, 0.0);
    for s in 0..b {
        for i in 0..n {
            out[(i * b + s) * od..(i * b + s + 1) * od].copy_from_slice(&obs[(s * n + i) * od..(s * n + i + 1) * od]);
        }
    }
}

impl Ddpg {
    /// Fresh networks for `n` agents with `od`-wide observations (GRU networks when `recurrent`).
    pub fn new(cfg: &OffPolicyConfig, n: usize, od: usize, recurrent: bool, seed: u64) -> Self {
        let g = if cfg.share_policy { 1 } else { n };
        let heads = if cfg.twin_q { 2 } else { 1 };
        let actor = Stack::new("actor", g, od, cfg.hidden, A, 0.01, recurrent, cfg.lr, cfg.adam_eps, seed ^ 0xA0);
        let critic = Stack::new(
            "critic",
            g,
            n * (od + A),
            cfg.hidden,
            heads,
            0.01,
            recurrent,
            cfg.lr,
            cfg.adam_eps,
            seed ^ 0xC0,
        );
        Ddpg { actor, critic, n, od, scratch: Scratch::default() }
    }

    /// Critic inputs `[blocks * B, N od + N A]` from `obs [B, N, od]` and one-hot
    /// actions `[B, N, A]`, the same rows repeated for each of `blocks` blocks.
    fn critic_input(obs: &[f32], onehot: &[f32], n: usize, od: usize, blocks: usize, x: &mut Vec<f32>) {
        let b = obs.len() / (n * od);
        let w = n * (od + A);
        x.resize(blocks * b * w, 0.0);
        for j in 0..blocks {
            for s in 0..b {
                let r = &mut x[(j * b + s) * w..(j * b + s + 1) * w];
                r[..n * od].copy_from_slice(&obs[s * n * od..(s + 1) * n * od]);
                r[n * od..].copy_from_slice(&onehot[s * n * A..(s + 1) * n * A]);
            }
        }
    }

    /// Critic inputs `[steps, blocks, B, w]` of an episode batch: at step `tt`, sample
    /// `r`, the state of `sb` and the one-hot actions `onehot [steps, B, N, A]`, the
    /// same rows for each of `blocks` blocks.
    #[allow(clippy::too_many_arguments)]
    fn seq_critic_input(
        sb: &SeqBatch,
        onehot: &[f32],
        n: usize,
        od: usize,
        steps: usize,
        blocks: usize,
        x: &mut Vec<f32>,
    ) {
        let (b, w) = (sb.b, n * (od + A));
        x.resize(steps * blocks * b * w, 0.0);
        for tt in 0..steps {
            for j in 0..blocks {
                for r in 0..b {
                    let row = &mut x[((tt * blocks + j) * b + r) * w..((tt * blocks + j) * b + r + 1) * w];
                    row[..n * od].copy_from_slice(&sb.state[(tt * b + r) * n * od..(tt * b + r + 1) * n * od]);
                    row[n * od..].copy_from_slice(&onehot[(tt * b + r) * n * A..(tt * b + r + 1) * n * A]);
                }
            }
        }
    }

    /// The buffer's actions as one-hot rows: `out [len, A]`, zeroed first.
    fn onehot_actions(actions: &[u8], out: &mut Vec<f32>) {
        out.clear();
        out.resize(actions.len() * A, 0.0);
        for (k, &a) in actions.iter().enumerate() {
            out[k * A + a as usize] = 1.0;
        }
    }

    /// The end of an update, MLP or recurrent: the critic's backward from `dq` (in the
    /// scratch) and its step; then, every `policy_delay` updates, the actor's loss and
    /// gradient (`actor_grad`), its step and the soft target updates.
    fn finish_update(
        &mut self,
        cfg: &OffPolicyConfig,
        update: u64,
        mut st: DdpgStats,
        actor_grad: impl FnOnce(&mut Self) -> f32,
    ) -> DdpgStats {
        let s = &mut self.scratch;
        s.grads.clear();
        s.grads.resize(self.critic.params.len(), 0.0);
        self.critic.backward(&mut s.cc, &s.dq, Some(&mut s.grads));
        st.critic_grad_norm = self.critic.step(&mut s.grads, cfg.max_grad_norm);
        if (update + 1) % cfg.policy_delay as u64 != 0 {
            return st;
        }
        st.actor_loss = Some(actor_grad(self));
        let mut grads = std::mem::take(&mut self.scratch.grads);
        st.actor_grad_norm = Some(self.actor.step(&mut grads, cfg.max_grad_norm));
        self.scratch.grads = grads;
        if let TargetUpdate::Soft { tau } = cfg.target_update {
            self.actor.soft_update(tau);
            self.critic.soft_update(tau);
        }
        st
    }

    /// One critic update (and, every `policy_delay` updates, one actor update and the
    /// soft target update); `update` counts the critic updates so far (from 0).
    pub fn update(&mut self, cfg: &OffPolicyConfig, batch: &Batch, seed: u64, update: u64) -> DdpgStats {
        let (n, od, b) = (self.n, self.od, batch.b);
        let s = &mut self.scratch;
        let heads = self.critic.dout();
        let cblocks = self.critic.trunks.len();
        let mut st = DdpgStats::default();
        // Target actions from the target actors: greedy one-hot (MADDPG) or a Gumbel sample (MATD3).
        agent_major(&batch.next_obs, n, od, &mut s.x);
        self.actor.forward(true, &mut s.ct, &s.x, 1, n, b);
        s.onehot.resize(b * n * A, 0.0);
        for i in 0..n {
            let z = self.actor.out(&s.ct, i);
            for r in 0..b {
                let zr = &z[r * A..(r + 1) * A];
                let mut pert = [0.0f32; A];
                for k in 0..A {
                    pert[k] = if cfg.target_gumbel {
                        zr[k] + gumbel(uniform(seed ^ SALT_TARGET_GUMBEL, update, r as u64, i as u64, k as u64))
                    } else {
                        zr[k]
                    };
                }
                onehot_argmax(&pert, A, &mut s.onehot[(r * n + i) * A..(r * n + i + 1) * A]);
            }
        }
        Self::critic_input(&batch.next_obs, &s.onehot, n, od, cblocks, &mut s.x);
        self.critic.forward(true, &mut s.ct, &s.x, 1, cblocks, b);
        s.y.resize(cblocks, Vec::new());
        for j in 0..cblocks {
            s.y[j].resize(b, 0.0);
            td_targets(&batch.rewards, &batch.dones, self.critic.out(&s.ct, j), heads, cfg.gamma, &mut s.y[j]);
        }
        // Critic regression on the buffer's actions.
        Self::onehot_actions(&batch.actions, &mut s.onehot);
        Self::critic_input(&batch.obs, &s.onehot, n, od, cblocks, &mut s.x);
        self.critic.forward(false, &mut s.cc, &s.x, 1, cblocks, b);
        s.dq.resize(cblocks * b * heads, 0.0);
        let mut loss = 0.0;
        for j in 0..cblocks {
            let q = self.critic.out(&s.cc, j);
            st.q_mean += q.chunks_exact(heads).map(|r| r[0]).sum::<f32>() / (b * cblocks) as f32;
            loss += mse_heads(q, &s.y[j], heads, b, &mut s.dq[j * b * heads..(j + 1) * b * heads]);
        }
        st.critic_loss = (loss / cblocks as f64) as f32;
        self.finish_update(cfg, update, st, |d| d.actor_grad(batch, seed, update, cfg.actor_logit_reg))
    }

    /// One update on whole episodes (RMADDPG, RMATD3): actors and critics are GRU
    /// networks run over each episode from a zero state. The critic reads, at step
    /// `tt`, all observations and all one-hot actions of that step; the target of step
    /// `tt < t` is `r + gamma (1 - done) min_h Q'_h(h'_tt; s_tt+1, a'_tt+1)`: the
    /// target critic's state `h'_tt` after the episode's own observations and the
    /// buffer's actions up to step `tt`, then one step with the target actors' actions
    /// at `tt + 1` (as the authors' R-MADDPG; the history holds the actions taken, not
    /// ones the target actors would have taken).
    pub fn update_seq(&mut self, cfg: &OffPolicyConfig, sb: &SeqBatch, seed: u64, update: u64) -> DdpgStats {
        let (n, od, b, t) = (self.n, self.od, sb.b, sb.t);
        let heads = self.critic.dout();
        let cblocks = self.critic.trunks.len();
        let mut st = DdpgStats::default();
        let s = &mut self.scratch;
        // Target actions at every step.
        self.actor.forward(true, &mut s.ct, &sb.obs, t + 1, n, b);
        let mut oh_t = vec![0.0f32; (t + 1) * b * n * A];
        for tt in 0..=t {
            for i in 0..n {
                let z = self.actor.out_at(&s.ct, tt, i);
                for r in 0..b {
                    let mut p = [0.0f32; A];
                    for k in 0..A {
                        p[k] = z[r * A + k];
                        if cfg.target_gumbel {
                            let key =
                                uniform(seed ^ SALT_TARGET_GUMBEL, update, (tt * b + r) as u64, i as u64, k as u64);
                            p[k] += gumbel(key);
                        }
                    }
                    let o = ((tt * b + r) * n + i) * A;
                    onehot_argmax(&p, A, &mut oh_t[o..o + A]);
                }
            }
        }
        // The target critic's history: the buffer's actions at steps 0..t-1.
        let mut oh_b = Vec::new();
        Self::onehot_actions(&sb.actions, &mut oh_b);
        Self::seq_critic_input(sb, &oh_b, n, od, t, cblocks, &mut s.x);
        self.critic.forward(true, &mut s.ct, &s.x, t, cblocks, b);
        let h_after: Vec<Vec<f32>> =
            (0..self.critic.passes(cblocks)).map(|j| self.critic.states_after(&s.ct, j).to_vec()).collect();
        // Then one step from each state with step tt+1's state and target actions (the
        // inputs of steps 1..=t).
        Self::seq_critic_input(sb, &oh_t, n, od, t + 1, cblocks, &mut s.x);
        let w = n * (od + A);
        self.critic.forward_from(true, &mut s.ct, &s.x[cblocks * b * w..], t, cblocks, b, &h_after);
        s.y.resize(cblocks, Vec::new());
        for j in 0..cblocks {
            s.y[j].resize(t * b, 0.0);
            for tt in 0..t {
                let q1 = self.critic.out_at(&s.ct, tt, j);
                let (r0, r1) = (tt * b, (tt + 1) * b);
                td_targets(&sb.rewards[r0..r1], &sb.dones[r0..r1], q1, heads, cfg.gamma, &mut s.y[j][r0..r1]);
            }
        }
        // Online critic on the buffer's actions.
        Self::seq_critic_input(sb, &oh_b, n, od, t, cblocks, &mut s.x);
        self.critic.forward(false, &mut s.cc, &s.x, t, cblocks, b);
        s.dq.clear();
        s.dq.resize(t * cblocks * b * heads, 0.0);
        let mut loss = 0.0;
        for tt in 0..t {
            for j in 0..cblocks {
                let q = self.critic.out_at(&s.cc, tt, j);
                st.q_mean += q.chunks_exact(heads).map(|r| r[0]).sum::<f32>() / (t * b * cblocks) as f32;
                let o = (tt * cblocks + j) * b * heads;
                loss += mse_heads(q, &s.y[j][tt * b..(tt + 1) * b], heads, t * b, &mut s.dq[o..o + b * heads]);
            }
        }
        st.critic_loss = (loss / cblocks as f64) as f32;
        self.finish_update(cfg, update, st, |d| d.actor_grad_seq(sb, seed, update, cfg.actor_logit_reg))
    }

    /// RMADDPG's actor loss over whole episodes, its gradient left in the scratch
    /// gradient: at every step `tt`, `-Q(h_tt; s_tt, a)` with agent i's action its
    /// straight-through Gumbel sample and the others' the buffer's, where the critic's
    /// state `h_tt` comes from the buffer's observations and actions before `tt` (as
    /// the authors': only step `tt`'s action is the actor's, and no gradient runs
    /// through the critic's history).
    pub fn actor_grad_seq(&mut self, sb: &SeqBatch, seed: u64, update: u64, logit_reg: f32) -> f32 {
        let (n, od, b, t) = (self.n, self.od, sb.b, sb.t);
        let heads = self.critic.dout();
        let w = n * (od + A);
        let s = &mut self.scratch;
        let mut oh_b = Vec::new();
        Self::onehot_actions(&sb.actions, &mut oh_b);
        // Actor: at every step, agent i's action its straight-through Gumbel sample.
        self.actor.forward(false, &mut s.ca, &sb.obs[..t * n * b * od], t, n, b);
        s.soft.resize(t * n * b * A, 0.0);
        s.hard.resize(t * n * b * A, 0.0);
        s.u.resize(b * A, 0.0);
        for tt in 0..t {
            for i in 0..n {
                for r in 0..b {
                    for k in 0..A {
                        let key = uniform(seed ^ SALT_UPDATE_GUMBEL, update, (tt * b + r) as u64, i as u64, k as u64);
                        s.u[r * A + k] = key;
                    }
                }
                let o = (tt * n + i) * b * A;
                let z = self.actor.out_at(&s.ca, tt, i);
                st_fwd(z, &s.u, A, 1.0, &mut s.soft[o..o + b * A], &mut s.hard[o..o + b * A]);
            }
        }
        // The critic's states before each step, over the buffer's actions (block i for
        // agent i's loss: critic i when there is one per agent).
        Self::seq_critic_input(sb, &oh_b, n, od, t, n, &mut s.x);
        self.critic.forward(false, &mut s.cc, &s.x, t, n, b);
        let h_before: Vec<Vec<f32>> = (0..self.critic.passes(n)).map(|j| self.critic.states_before(&s.cc, j)).collect();
        for tt in 0..t {
            for i in 0..n {
                for r in 0..b {
                    let row = ((tt * n + i) * b + r) * w;
                    let h = ((tt * n + i) * b + r) * A;
                    s.x[row + n * od + i * A..row + n * od + (i + 1) * A].copy_from_slice(&s.hard[h..h + A]);
                }
            }
        }
        self.critic.forward_from(false, &mut s.cc, &s.x, t, n, b, &h_before);
        let scale = if self.actor.shared() { (t * n * b) as f32 } else { (t * b) as f32 };
        s.dq.clear();
        s.dq.resize(t * n * b * heads, 0.0);
        let mut aloss = 0.0f64;
        for tt in 0..t {
            for i in 0..n {
                let q = self.critic.out_at(&s.cc, tt, i);
                for r in 0..b {
                    aloss -= q[r * heads] as f64;
                    s.dq[((tt * n + i) * b + r) * heads] = -1.0 / scale;
                }
            }
        }
        self.critic.backward(&mut s.cc, &s.dq, None);
        s.dl.resize(t * n * b * A, 0.0);
        let mut dhard = vec![0.0f32; b * A];
        let f = logit_reg / (scale * A as f32);
        for tt in 0..t {
            for i in 0..n {
                let dx = self.critic.dx_at(&s.cc, tt, i);
                for r in 0..b {
                    dhard[r * A..(r + 1) * A]
                        .copy_from_slice(&dx[r * w + n * od + i * A..r * w + n * od + (i + 1) * A]);
                }
                let o = (tt * n + i) * b * A;
                st_bwd(&s.soft[o..o + b * A], &dhard, A, 1.0, &mut s.dl[o..o + b * A]);
                if f > 0.0 {
                    let z = self.actor.out_at(&s.ca, tt, i);
                    for (d, &zk) in s.dl[o..o + b * A].iter_mut().zip(z) {
                        *d += 2.0 * f * zk;
                    }
                }
            }
        }
        s.grads.clear();
        s.grads.resize(self.actor.params.len(), 0.0);
        self.actor.backward(&mut s.ca, &s.dl, Some(&mut s.grads));
        (aloss / (t * n * b) as f64) as f32
    }

    /// The actor loss `-Q_1(s, a)` (agent i's action its straight-through Gumbel sample,
    /// the others' the buffer's) of `batch`, its gradient left in the scratch gradient.
    /// The critic's input `[B, w]` of block i is kept for tests.
    pub fn actor_grad(&mut self, batch: &Batch, seed: u64, update: u64, logit_reg: f32) -> f32 {
        let (n, od, b) = (self.n, self.od, batch.b);
        let heads = self.critic.dout();
        let s = &mut self.scratch;
        Self::onehot_actions(&batch.actions, &mut s.onehot);
        // Actor: agent i's action replaced by its straight-through Gumbel sample, the
        // others' from the buffer; loss -Q (head 0), mean over the samples (and the
        // agents, when one actor is shared).
        agent_major(&batch.obs, n, od, &mut s.x);
        self.actor.forward(false, &mut s.ca, &s.x, 1, n, b);
        s.soft.resize(n * b * A, 0.0);
        s.hard.resize(n * b * A, 0.0);
        s.u.resize(b * A, 0.0);
        for i in 0..n {
            for r in 0..b {
                for k in 0..A {
                    s.u[r * A + k] = uniform(seed ^ SALT_UPDATE_GUMBEL, update, r as u64, i as u64, k as u64);
                }
            }
            let z = self.actor.out(&s.ca, i);
            st_fwd(z, &s.u, A, 1.0, &mut s.soft[i * b * A..(i + 1) * b * A], &mut s.hard[i * b * A..(i + 1) * b * A]);
        }
        // Critic inputs: block i = the batch with agent i's action replaced.
        let w = n * (od + A);
        let ablocks = n;
        Self::critic_input(&batch.obs, &s.onehot, n, od, ablocks, &mut s.x);
        for i in 0..n {
            for r in 0..b {
                let row = &mut s.x[(i * b + r) * w..(i * b + r + 1) * w];
                row[n * od + i * A..n * od + (i + 1) * A]
                    .copy_from_slice(&s.hard[(i * b + r) * A..(i * b + r + 1) * A]);
            }
        }
        // One critic per agent: block i through critic i; a shared critic takes all blocks.
        self.critic.forward(false, &mut s.cc, &s.x, 1, ablocks, b);
        let scale = if self.actor.shared() { (n * b) as f32 } else { b as f32 };
        s.dq.clear();
        s.dq.resize(ablocks * b * heads, 0.0);
        let mut aloss = 0.0f64;
        for i in 0..n {
            let q = self.critic.out(&s.cc, i);
            for r in 0..b {
                aloss -= q[r * heads] as f64;
                s.dq[(i * b + r) * heads] = -1.0 / scale;
            }
        }
        self.critic.backward(&mut s.cc, &s.dq, None);
        s.dl.resize(n * b * A, 0.0);
        for i in 0..n {
            let dx = self.critic.dx(&s.cc, i);
            let mut dhard = vec![0.0f32; b * A];
            for r in 0..b {
                dhard[r * A..(r + 1) * A].copy_from_slice(&dx[r * w + n * od + i * A..r * w + n * od + (i + 1) * A]);
            }
            st_bwd(&s.soft[i * b * A..(i + 1) * b * A], &dhard, A, 1.0, &mut s.dl[i * b * A..(i + 1) * b * A]);
            // The logit regulariser reg * mean(z^2) (Lowe et al.'s MADDPG: 1e-3).
            if logit_reg > 0.0 {
                let z = self.actor.out(&s.ca, i);
                let f = logit_reg / (scale * A as f32);
                for (d, &zk) in s.dl[i * b * A..(i + 1) * b * A].iter_mut().zip(z) {
                    *d += 2.0 * f * zk;
                    aloss += (f * zk * zk) as f64 * (n * b) as f64;
                }
            }
        }
        s.grads.clear();
        s.grads.resize(self.actor.params.len(), 0.0);
        self.actor.backward(&mut s.ca, &s.dl, Some(&mut s.grads));
        (aloss / (n * b) as f64) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::AlgorithmKind;
    use rand::{Rng, SeedableRng};

    pub(super) fn batch(n: usize, od: usize, b: usize, seed: u64) -> Batch {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        let mut v = |k: usize| (0..k).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
        let (obs, next_obs, rewards) = (v(b * n * od), v(b * n * od), v(b));
        let actions = (0..b * n).map(|k| (k * 7 % A) as u8).collect();
        Batch { b, obs, next_obs, actions, rewards, dones: (0..b).map(|k| k % 3 == 0).collect() }
    }

    /// The actor loss with agent i's action `hard0 + y(theta) - y(theta0)` (the
    /// straight-through estimator's function), from actor parameters `theta`.
    fn st_loss(d: &Ddpg, theta: &[f32], bt: &Batch, seed: u64, update: u64, soft0: &[f32], hard0: &[f32]) -> f64 {
        let (n, od, b) = (d.n, d.od, bt.b);
        let mut actor = Stack { params: theta.to_vec(), ..clone_stack(&d.actor) };
        actor.target = theta.to_vec();
        let mut x = Vec::new();
        agent_major(&bt.obs, n, od, &mut x);
        let mut ca = StackCache::default();
        actor.forward(false, &mut ca, &x, 1, n, b);
        let w = n * (od + A);
        let mut cx = vec![0.0f32; n * b * w];
        let (mut y, mut h) = (vec![0.0f32; b * A], vec![0.0f32; b * A]);
        for i in 0..n {
            let mut u = vec![0.0f32; b * A];
            for r in 0..b {
                for k in 0..A {
                    u[r * A + k] = uniform(seed ^ SALT_UPDATE_GUMBEL, update, r as u64, i as u64, k as u64);
                }
            }
            st_fwd(actor.out(&ca, i), &u, A, 1.0, &mut y, &mut h);
            for r in 0..b {
                let row = &mut cx[(i * b + r) * w..(i * b + r + 1) * w];
                row[..n * od].copy_from_slice(&bt.obs[r * n * od..(r + 1) * n * od]);
                for j in 0..n {
                    row[n * od + j * A + bt.actions[r * n + j] as usize] = 1.0;
                }
                for k in 0..A {
                    let e = (i * b + r) * A + k;
                    row[n * od + i * A + k] = hard0[e] + y[r * A + k] - soft0[e];
                }
            }
        }
        let mut cc = StackCache::default();
        d.critic.forward(false, &mut cc, &cx, 1, n, b);
        let heads = d.critic.dout();
        let scale = if d.actor.shared() { (n * b) as f64 } else { b as f64 };
        (0..n).map(|i| d.critic.out(&cc, i).chunks_exact(heads).map(|q| -(q[0] as f64)).sum::<f64>()).sum::<f64>()
            / scale
    }

    fn clone_stack(s: &Stack) -> Stack {
        Stack {
            trunks: s.trunks.clone(),
            ranges: s.ranges.clone(),
            layout: s.layout.clone(),
            params: s.params.clone(),
            target: s.target.clone(),
            adam: s.adam.clone(),
        }
    }

    /// Every third actor parameter's gradient against central differences of `loss`
    /// (the smallest relative error over three step sizes: the straight-through
    /// function has kinks where the hard sample flips).
    fn check_actor_grad(kind: AlgorithmKind, theta0: &[f32], grads: &[f32], loss: impl Fn(&[f32]) -> f64) {
        let mut worst = 0.0f64;
        for k in (0..theta0.len()).step_by(3) {
            let mut best = f64::INFINITY;
            for eps in [1e-3f32, 3e-4, 1e-4] {
                let mut t = theta0.to_vec();
                t[k] += eps;
                let fp = loss(&t);
                t[k] -= 2.0 * eps;
                let fm = loss(&t);
                let fd = (fp - fm) / (2.0 * eps as f64);
                let g = grads[k] as f64;
                best = best.min((fd - g).abs() / 1f64.max(fd.abs().max(g.abs())));
            }
            assert!(best < 5e-3, "{kind:?} actor param {k}: rel err {best:.2e}");
            worst = worst.max(best);
        }
        assert!(grads.iter().any(|g| g.abs() > 1e-4), "{kind:?}: a vanishing gradient checks nothing");
        eprintln!("{kind:?}: worst rel err {worst:.2e}");
    }

    #[test]
    fn the_actor_gradient_through_critic_and_gumbel_matches_finite_differences() {
        // Shared and per-agent actors, one and two Q heads: the composed backward (critic
        // input gradient -> straight-through Gumbel -> actor) against central differences
        // of the straight-through function.
        for (kind, share) in [(AlgorithmKind::Maddpg, true), (AlgorithmKind::Matd3, false)] {
            let mut cfg = OffPolicyConfig::authors(kind);
            cfg.hidden = 8;
            cfg.share_policy = share;
            let (n, od, b) = (2, 3, 6);
            let mut d = Ddpg::new(&cfg, n, od, false, 5);
            // Larger output weights than the 0.01 init, so that the logits matter.
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
            for p in d.actor.params.iter_mut().chain(d.critic.params.iter_mut()) {
                *p += rng.random_range(-0.3f32..0.3);
            }
            let bt = batch(n, od, b, 3);
            d.actor_grad(&bt, 11, 4, 0.0);
            let grads = d.scratch.grads.clone();
            let (soft0, hard0) = (d.scratch.soft.clone(), d.scratch.hard.clone());
            let theta0 = d.actor.params.clone();
            check_actor_grad(kind, &theta0, &grads, |t| st_loss(&d, t, &bt, 11, 4, &soft0, &hard0));
        }
    }

    fn seq_batch(n: usize, od: usize, b: usize, t: usize, seed: u64) -> SeqBatch {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(seed);
        // [B, t + 1, N, od] episodes, laid out as the buffer's sample does.
        let ep: Vec<f32> = (0..b * (t + 1) * n * od).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let mut sb = SeqBatch {
            b,
            t,
            obs: vec![0.0; (t + 1) * n * b * od],
            state: vec![0.0; (t + 1) * b * n * od],
            actions: (0..t * b * n).map(|k| (k * 3 % A) as u8).collect(),
            rewards: (0..t * b).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            dones: (0..t * b).map(|k| k / b == t - 1).collect(),
        };
        for r in 0..b {
            for tt in 0..=t {
                for i in 0..n {
                    let v = &ep[((r * (t + 1) + tt) * n + i) * od..((r * (t + 1) + tt) * n + i + 1) * od];
                    sb.obs[((tt * n + i) * b + r) * od..((tt * n + i) * b + r + 1) * od].copy_from_slice(v);
                    sb.state[((tt * b + r) * n + i) * od..((tt * b + r) * n + i + 1) * od].copy_from_slice(v);
                }
            }
        }
        sb
    }

    /// Critic inputs `[steps, blocks, b, w]` built directly (not by the code under
    /// test): step `st`'s state of `sb`, agent `i`'s one-hot action `action(st, r, i)`,
    /// the same rows in every block.
    fn critic_rows(
        sb: &SeqBatch,
        n: usize,
        od: usize,
        steps: usize,
        blocks: usize,
        action: impl Fn(usize, usize, usize) -> usize,
    ) -> Vec<f32> {
        let (b, w) = (sb.b, n * (od + A));
        let mut x = vec![0.0f32; steps * blocks * b * w];
        for st in 0..steps {
            for j in 0..blocks {
                for r in 0..b {
                    let row = &mut x[((st * blocks + j) * b + r) * w..((st * blocks + j) * b + r + 1) * w];
                    row[..n * od].copy_from_slice(&sb.state[(st * b + r) * n * od..(st * b + r + 1) * n * od]);
                    for i in 0..n {
                        row[n * od + i * A + action(st, r, i)] = 1.0;
                    }
                }
            }
        }
        x
    }

    fn st_loss_seq(
        d: &Ddpg,
        theta: &[f32],
        sb: &SeqBatch,
        seed: u64,
        update: u64,
        soft0: &[f32],
        hard0: &[f32],
    ) -> f64 {
        let (n, od, b, t) = (d.n, d.od, sb.b, sb.t);
        let mut actor = clone_stack(&d.actor);
        actor.params = theta.to_vec();
        let mut ca = StackCache::default();
        actor.forward(false, &mut ca, &sb.obs[..t * n * b * od], t, n, b);
        let w = n * (od + A);
        // The critic's inputs over the buffer's actions, `[t, n blocks, b, w]`.
        let buf = critic_rows(sb, n, od, t, n, |st, r, j| sb.actions[(st * b + r) * n + j] as usize);
        let heads = d.critic.dout();
        let (mut y, mut h) = (vec![0.0f32; b * A], vec![0.0f32; b * A]);
        let mut l = 0.0;
        for tt in 0..t {
            // Step tt's loss: the critic run from step 0 over the buffer's actions, with
            // agent i's action at step tt (only) the actor's; its output at step tt.
            let mut cx = buf[..(tt + 1) * n * b * w].to_vec();
            for i in 0..n {
                let mut u = vec![0.0f32; b * A];
                for r in 0..b {
                    for k in 0..A {
                        u[r * A + k] =
                            uniform(seed ^ SALT_UPDATE_GUMBEL, update, (tt * b + r) as u64, i as u64, k as u64);
                    }
                }
                st_fwd(actor.out_at(&ca, tt, i), &u, A, 1.0, &mut y, &mut h);
                for r in 0..b {
                    let row = &mut cx[((tt * n + i) * b + r) * w..((tt * n + i) * b + r + 1) * w];
                    for k in 0..A {
                        let e = ((tt * n + i) * b + r) * A + k;
                        row[n * od + i * A + k] = hard0[e] + y[r * A + k] - soft0[e];
                    }
                }
            }
            let mut cc = StackCache::default();
            d.critic.forward(false, &mut cc, &cx, tt + 1, n, b);
            for i in 0..n {
                l -= d.critic.out_at(&cc, tt, i).chunks_exact(heads).map(|q| q[0] as f64).sum::<f64>();
            }
        }
        let scale = if d.actor.shared() { (t * n * b) as f64 } else { (t * b) as f64 };
        l / scale
    }

    #[test]
    fn the_recurrent_actor_gradient_through_gru_critic_and_gumbel_matches_finite_differences() {
        // RMADDPG (per-agent networks) and RMATD3 (shared, two heads): GRU actor and critic
        // over 3-step episodes; the composed backward against central differences.
        for (kind, share) in [(AlgorithmKind::Rmaddpg, false), (AlgorithmKind::Rmatd3, true)] {
            let mut cfg = OffPolicyConfig::authors(kind);
            cfg.hidden = 6;
            cfg.share_policy = share;
            let (n, od, b, t) = (2, 3, 4, 3);
            let mut d = Ddpg::new(&cfg, n, od, true, 8);
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(10);
            for p in d.actor.params.iter_mut().chain(d.critic.params.iter_mut()) {
                *p += rng.random_range(-0.3f32..0.3);
            }
            let sb = seq_batch(n, od, b, t, 4);
            d.actor_grad_seq(&sb, 12, 5, 0.0);
            let grads = d.scratch.grads.clone();
            let (soft0, hard0) = (d.scratch.soft.clone(), d.scratch.hard.clone());
            let theta0 = d.actor.params.clone();
            check_actor_grad(kind, &theta0, &grads, |th| st_loss_seq(&d, th, &sb, 12, 5, &soft0, &hard0));
        }
    }
    #[test]
    fn the_recurrent_td_target_steps_the_target_critic_from_the_buffers_history() {
        // RMADDPG (greedy target actions) with one critic per agent and RMATD3-style
        // shared twin heads without target noise: the target of step tt is the target
        // critic run from step 0 over the buffer's actions up to tt, then at tt + 1 the
        // target actors' greedy actions; computed here with whole passes of `forward`.
        for (kind, share) in [(AlgorithmKind::Rmaddpg, false), (AlgorithmKind::Rmatd3, true)] {
            let mut cfg = OffPolicyConfig::authors(kind);
            cfg.hidden = 6;
            cfg.share_policy = share;
            cfg.target_gumbel = false;
            let (n, od, b, t) = (2, 3, 4, 3);
            let mut d = Ddpg::new(&cfg, n, od, true, 8);
            let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(10);
            for p in d.actor.target.iter_mut().chain(d.critic.target.iter_mut()) {
                *p += rng.random_range(-0.3f32..0.3);
            }
            let sb = seq_batch(n, od, b, t, 4);
            let (actor_t, critic_t) = (d.actor.target.clone(), d.critic.target.clone());
            d.update_seq(&cfg, &sb, 12, 0);
            let ys = d.scratch.y.clone();
            // The reference, from the target networks as they were before the update.
            let mut actor = clone_stack(&d.actor);
            actor.target = actor_t;
            let mut critic = clone_stack(&d.critic);
            critic.target = critic_t;
            let mut ca = StackCache::default();
            actor.forward(true, &mut ca, &sb.obs, t + 1, n, b);
            let blocks = critic.trunks.len();
            let heads = critic.dout();
            let mut worst = 0.0f32;
            for tt in 0..t {
                let cx = critic_rows(&sb, n, od, tt + 2, blocks, |st, r, i| {
                    if st <= tt {
                        sb.actions[(st * b + r) * n + i] as usize
                    } else {
                        policy::gumbel::argmax(&actor.out_at(&ca, st, i)[r * A..(r + 1) * A])
                    }
                });
                let mut cc = StackCache::default();
                critic.forward(true, &mut cc, &cx, tt + 2, blocks, b);
                for j in 0..blocks {
                    let q = critic.out_at(&cc, tt + 1, j);
                    let mut y = vec![0.0f32; b];
                    let (r0, r1) = (tt * b, (tt + 1) * b);
                    td_targets(&sb.rewards[r0..r1], &sb.dones[r0..r1], q, heads, cfg.gamma, &mut y);
                    for r in 0..b {
                        let e = (ys[j][tt * b + r] - y[r]).abs();
                        assert!(e < 1e-5, "{kind:?} step {tt} block {j} row {r}: {} vs {}", ys[j][tt * b + r], y[r]);
                        worst = worst.max(e);
                    }
                }
            }
            // A target that does not depend on the history would not pass for every step.
            assert!(ys.iter().flatten().any(|y| y.abs() > 1e-3), "{kind:?}: targets all zero check nothing");
            eprintln!("{kind:?}: worst |y - y_ref| {worst:.2e}");
        }
    }
}
