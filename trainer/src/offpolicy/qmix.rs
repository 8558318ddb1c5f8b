//! The QMIX and VDN update on one minibatch: agent Q networks (one shared, or one
//! per agent), double-Q targets (the online network picks the next action, the
//! target network values it), the team value mixed by [`policy::mixer`]
//! (QMIX's hypernetworks over the concatenated observations, or VDN's sum), one
//! optimiser and one gradient-norm clip over agents and mixer together.

use super::buffer::{Batch, SeqBatch};
use super::ddpg::agent_major;
use super::nets::{Stack, StackCache};
use super::OffPolicyConfig;
use policy::gumbel::argmax;
use policy::layout::ParamLayout;
use policy::mixer::{vdn_bwd, vdn_fwd, QMixer, QMixerCache};
use policy::optim::Adam;
use rand::SeedableRng;
use shm_types::NUM_ACTIONS as A;

/// QMIX's mixer with its parameters, target and optimiser state.
pub struct Mixer {
    /// Architecture.
    pub mixer: QMixer,
    /// Names and shapes.
    pub layout: ParamLayout,
    /// Online parameters.
    pub params: Vec<f32>,
    /// Target parameters.
    pub target: Vec<f32>,
    /// Adam over `params`.
    pub adam: Adam,
}

/// Networks of QMIX / VDN.
pub struct Qmix {
    /// Agent Q networks `obs_i -> Q(obs_i, .)`.
    pub q: Stack,
    /// QMIX's mixer (None: VDN).
    pub mixer: Option<Mixer>,
    /// Agents.
    pub n: usize,
    /// Observation width.
    pub od: usize,
    s: Scratch,
}

#[derive(Default)]
struct Scratch {
    c_obs: StackCache,
    c_next: StackCache,
    c_tgt: StackCache,
    m_on: QMixerCache,
    m_tgt: QMixerCache,
    x: Vec<f32>,
    q: Vec<f32>,
    qn: Vec<f32>,
    tot: Vec<f32>,
    dtot: Vec<f32>,
    dq: Vec<f32>,
    dl: Vec<f32>,
    gq: Vec<f32>,
    gm: Vec<f32>,
}

/// What one update reports.
#[derive(Clone, Copy, Debug, Default)]
pub struct QmixStats {
    /// TD loss of the team value.
    pub loss: f32,
    /// Mean online team value of the batch.
    pub q_mean: f32,
    /// Gradient norm (agents and mixer) before clipping.
    pub grad_norm: f32,
}

impl Qmix {
    /// Fresh networks for `n` agents with `od`-wide observations; QMIX when `mix`, else
    /// VDN; GRU agent networks when `recurrent`.
    pub fn new(cfg: &OffPolicyConfig, n: usize, od: usize, mix: bool, recurrent: bool, seed: u64) -> Self {
        let g = if cfg.share_policy { 1 } else { n };
        let q = Stack::new("q", g, od, cfg.hidden, A, 0.01, recurrent, cfg.lr, cfg.adam_eps, seed ^ 0x90);
        let mixer = mix.then(|| {
            let mut layout = ParamLayout::new();
            let mixer = QMixer::new("mixer.", n, n * od, cfg.hypernet_hidden, cfg.mixer_embed, &mut layout);
            let mut params = vec![0.0; layout.len()];
            layout.init(&mut params, &mut rand_pcg::Pcg64Mcg::seed_from_u64(seed ^ 0x1717));
            let adam = Adam::new(params.len(), cfg.lr, cfg.adam_eps);
            Mixer { mixer, layout, target: params.clone(), params, adam }
        });
        Qmix { q, mixer, n, od, s: Scratch::default() }
    }

    /// One update.
    pub fn update(&mut self, cfg: &OffPolicyConfig, batch: &Batch) -> QmixStats {
        let (n, od, b) = (self.n, self.od, batch.b);
        let s = &mut self.s;
        // Chosen-action values q [B, N].
        agent_major(&batch.obs, n, od, &mut s.x);
        self.q.forward(false, &mut s.c_obs, &s.x, 1, n, b);
        s.q.resize(b * n, 0.0);
        for i in 0..n {
            let z = self.q.out(&s.c_obs, i);
            for r in 0..b {
                s.q[r * n + i] = z[r * A + batch.actions[r * n + i] as usize];
            }
        }
        // Double Q: argmax of the online network, value of the target network.
        agent_major(&batch.next_obs, n, od, &mut s.x);
        self.q.forward(false, &mut s.c_next, &s.x, 1, n, b);
        self.q.forward(true, &mut s.c_tgt, &s.x, 1, n, b);
        s.qn.resize(b * n, 0.0);
        for i in 0..n {
            let (zo, zt) = (self.q.out(&s.c_next, i), self.q.out(&s.c_tgt, i));
            for r in 0..b {
                s.qn[r * n + i] = zt[r * A + argmax(&zo[r * A..(r + 1) * A])];
            }
        }
        // Team values, the TD error and its gradient to the chosen-action Qs.
        let mut st = self.mix_td(cfg, (&batch.obs, &batch.next_obs), &batch.rewards, &batch.dones, b, n);
        let s = &mut self.s;
        s.dl.clear();
        s.dl.resize(n * b * A, 0.0);
        for i in 0..n {
            for r in 0..b {
                s.dl[(i * b + r) * A + batch.actions[r * n + i] as usize] = s.dq[r * n + i];
            }
        }
        self.q.backward(&mut s.c_obs, &s.dl, Some(&mut s.gq));
        st.grad_norm = self.clip_and_step(cfg);
        st
    }

    /// Team values of the chosen (`s.q`) and the target's next (`s.qn`) actions over
    /// `rows` rows (the mixer over `states` = (now, next), or VDN's sum), the squared TD
    /// error against `rewards + gamma (1 - done) * next`, and its gradient to the
    /// chosen-action values in `s.dq [rows, N]` (the mixer's to `s.gm`).
    fn mix_td(
        &mut self,
        cfg: &OffPolicyConfig,
        states: (&[f32], &[f32]),
        rewards: &[f32],
        dones: &[bool],
        rows: usize,
        n: usize,
    ) -> QmixStats {
        let s = &mut self.s;
        s.tot.resize(rows, 0.0);
        let mut y = vec![0.0f32; rows];
        match &self.mixer {
            Some(m) => {
                m.mixer.forward(&m.target, &mut s.m_tgt, &s.qn, states.1, rows);
                y.copy_from_slice(s.m_tgt.out());
                m.mixer.forward(&m.params, &mut s.m_on, &s.q, states.0, rows);
                s.tot.copy_from_slice(s.m_on.out());
            }
            None => {
                vdn_fwd(&s.qn, n, &mut y);
                vdn_fwd(&s.q, n, &mut s.tot);
            }
        }
        for k in 0..rows {
            y[k] = rewards[k] + if dones[k] { 0.0 } else { cfg.gamma * y[k] };
        }
        let mut st = QmixStats::default();
        s.dtot.resize(rows, 0.0);
        s.dq.resize(rows * n, 0.0);
        let mut loss = 0.0f64;
        for k in 0..rows {
            let e = s.tot[k] - y[k];
            loss += (e as f64).powi(2);
            s.dtot[k] = 2.0 * e / rows as f32;
            st.q_mean += s.tot[k] / rows as f32;
        }
        st.loss = (loss / rows as f64) as f32;
        s.gq.clear();
        s.gq.resize(self.q.params.len(), 0.0);
        match &self.mixer {
            Some(m) => {
                s.gm.clear();
                s.gm.resize(m.params.len(), 0.0);
                m.mixer.backward(&m.params, &mut s.m_on, &s.dtot, &mut s.gm, &mut s.dq);
            }
            None => vdn_bwd(&s.dtot, n, &mut s.dq),
        }
        st
    }

    /// One clip over agents and mixer (the authors' one optimiser), then the Adam steps;
    /// returns the norm before clipping.
    fn clip_and_step(&mut self, cfg: &OffPolicyConfig) -> f32 {
        let s = &mut self.s;
        let has_mixer = self.mixer.is_some();
        let sumsq: f64 =
            s.gq.iter().chain(if has_mixer { s.gm.iter() } else { [].iter() }).map(|&g| (g as f64).powi(2)).sum();
        let norm = sumsq.sqrt() as f32;
        if norm.is_finite() && norm > cfg.max_grad_norm {
            let f = cfg.max_grad_norm / (norm + 1e-6);
            s.gq.iter_mut().for_each(|g| *g *= f);
            s.gm.iter_mut().for_each(|g| *g *= f);
        }
        self.q.adam.step(&mut self.q.params, &s.gq);
        if let Some(m) = &mut self.mixer {
            m.adam.step(&mut m.params, &s.gm);
        }
        norm
    }

    /// One update on whole episodes (the recurrent variants): the agent networks run
    /// over the `t + 1` observations of each episode from a zero state, the TD error of
    /// every step `tt < t` counts once (mean over steps and episodes).
    pub fn update_seq(&mut self, cfg: &OffPolicyConfig, sb: &SeqBatch) -> QmixStats {
        let (n, od, b, t) = (self.n, self.od, sb.b, sb.t);
        let rows = t * b;
        let s = &mut self.s;
        self.q.forward(false, &mut s.c_obs, &sb.obs, t + 1, n, b);
        self.q.forward(true, &mut s.c_tgt, &sb.obs, t + 1, n, b);
        s.q.resize(rows * n, 0.0);
        s.qn.resize(rows * n, 0.0);
        for tt in 0..t {
            for i in 0..n {
                let zo = self.q.out_at(&s.c_obs, tt, i);
                let zo1 = self.q.out_at(&s.c_obs, tt + 1, i);
                let zt1 = self.q.out_at(&s.c_tgt, tt + 1, i);
                for r in 0..b {
                    let k = (tt * b + r) * n + i;
                    s.q[k] = zo[r * A + sb.actions[k] as usize];
                    s.qn[k] = zt1[r * A + argmax(&zo1[r * A..(r + 1) * A])];
                }
            }
        }
        let sw = n * od;
        let (st_now, st_next) = (&sb.state[..rows * sw], &sb.state[b * sw..(t + 1) * b * sw]);
        let mut st = self.mix_td(cfg, (st_now, st_next), &sb.rewards, &sb.dones, rows, n);
        let s = &mut self.s;
        s.dl.clear();
        s.dl.resize((t + 1) * n * b * A, 0.0);
        for tt in 0..t {
            for i in 0..n {
                for r in 0..b {
                    let k = (tt * b + r) * n + i;
                    s.dl[((tt * n + i) * b + r) * A + sb.actions[k] as usize] = s.dq[k];
                }
            }
        }
        self.q.backward(&mut s.c_obs, &s.dl, Some(&mut s.gq));
        st.grad_norm = self.clip_and_step(cfg);
        st
    }

    /// `target <- tau params + (1 - tau) target` for agents and mixer.
    pub fn soft_update(&mut self, tau: f32) {
        self.q.soft_update(tau);
        if let Some(m) = &mut self.mixer {
            for (t, &p) in m.target.iter_mut().zip(&m.params) {
                *t = tau * p + (1.0 - tau) * *t;
            }
        }
    }

    /// `target <- params` for agents and mixer.
    pub fn hard_update(&mut self) {
        self.q.hard_update();
        if let Some(m) = &mut self.mixer {
            m.target.copy_from_slice(&m.params);
        }
    }
}
