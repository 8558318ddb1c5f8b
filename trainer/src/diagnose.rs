//! `trainer diagnose`: what changes inside a policy, and in its episodes, when
//! it runs with more agents than it was trained with.
//!
//! For one setting (agents m, obstacle range, spawn scale) it runs greedy
//! episodes (as `trainer eval`), then replays them through the batched actor
//! in one pass (the same function the rollout ran: the greedy actions are
//! checked against it) and measures:
//! - what an agent senses: in-degree per step by sender type;
//! - the GNN's activations: mean L2 norm of each layer's agent states, and of
//!   the layer-0 sum binned by in-degree; the norm of `x_agg` against the
//!   local observation's beside it in the actor's input LayerNorm;
//! - where failures happen: per agent that never reached its goal, whether it
//!   came within 0.1 (hovered near), whether its goal lies within 0.15 of
//!   another goal or of an obstacle (a contested goal), how far it ended, and
//!   how often its actions reversed (+x then -x, +y then -y);
//! - where collisions happen: agent-agent overlaps split by whether one of
//!   the two is within 0.15 of its own goal, and obstacle overlaps;
//! - the success rate with sampled instead of greedy actions.
//!
//! With a contact shield (`trainer diagnose --shield`) the greedy episodes take
//! the shield's actions (`world_server::shield`); everything above is measured
//! on them, the replay then checks the shield's actions are the replayed logits'
//! choice only when the shield kept the argmax, and the sampled run stays unshielded.
//!
//! Trainer docs (`trainer/SCALING.md`) hold what it found.

use crate::eval::EVAL_SEED_OFFSET;
use crate::model::Model;
use crate::rollout::{Collector, Rollout};
use policy::{ActorCache, SeqInput};
use serde::Serialize;
use shm_types::{GraphBatch, NUM_ACTIONS, TYPE_AGENT, TYPE_GOAL, TYPE_OBSTACLE};
use world_server::shield::ShieldConfig;
use world_server::EnvConfig;

/// In-degree buckets of the layer-0 norm table (lower bounds).
pub const DEGREE_BUCKETS: [usize; 6] = [0, 5, 10, 20, 40, 80];

/// Mean and percentiles of a sample.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct Dist {
    /// Mean.
    pub mean: f32,
    /// Median.
    pub p50: f32,
    /// 95th percentile.
    pub p95: f32,
    /// Largest value.
    pub max: f32,
}

impl Dist {
    fn of(mut v: Vec<f32>) -> Dist {
        if v.is_empty() {
            return Dist::default();
        }
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |f: f32| v[((v.len() - 1) as f32 * f).round() as usize];
        Dist { mean: v.iter().sum::<f32>() / v.len() as f32, p50: q(0.5), p95: q(0.95), max: v[v.len() - 1] }
    }
}

/// Everything `trainer diagnose` measures for one setting.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Diagnosis {
    /// Agents per world.
    pub agents: usize,
    /// Obstacles per episode, smallest and largest.
    pub obstacles: (usize, usize),
    /// Spawn boxes scale.
    pub spawn_scale: f32,
    /// Episodes.
    pub episodes: usize,
    /// The greedy actions went through the contact shield.
    pub shield: bool,
    /// Greedy success rate (%).
    pub success_greedy: f32,
    /// Sampled-action success rate (%), same episodes.
    pub success_sampled: f32,
    /// Mean collisions per agent per episode (#col / m), greedy.
    pub col_per_agent: f32,
    /// In-degree per agent-step: all senders, agents, goals, obstacles.
    pub degree: Dist,
    /// In-degree from other agents.
    pub degree_agents: Dist,
    /// In-degree from goals (own and others').
    pub degree_goals: Dist,
    /// In-degree from obstacles.
    pub degree_obstacles: Dist,
    /// Mean L2 norm of the agents' GNN state after each layer (0 = layer-0 sum).
    pub layer_norm: Vec<f32>,
    /// Mean L2 norm of the layer-0 sum per in-degree bucket ([`DEGREE_BUCKETS`]); NaN: empty.
    pub layer0_norm_by_degree: Vec<f32>,
    /// Agent-steps per in-degree bucket.
    pub steps_by_degree: Vec<usize>,
    /// Mean of `|x_agg| / |o_i|` in the actor's input.
    pub xagg_over_obs: f32,
    /// Agents that never reached their goal, per episode.
    pub failed_agents_per_episode: f32,
    /// Of the failed agents: fraction that came within 0.1 of the goal (hovered near it).
    pub failed_hovered: f32,
    /// Of the failed agents: fraction whose goal lies within 0.15 of another goal.
    pub failed_goal_near_goal: f32,
    /// Of the failed agents: fraction whose goal lies within 0.15 of an obstacle.
    pub failed_goal_near_obstacle: f32,
    /// Of the failed agents: fraction that ended farther than 0.3 from the goal.
    pub failed_far: f32,
    /// Same fractions over all agents' goals, for comparison: goal within 0.15 of another goal.
    pub all_goal_near_goal: f32,
    /// All agents' goals within 0.15 of an obstacle.
    pub all_goal_near_obstacle: f32,
    /// Action reversals per agent per episode: agents that reached / that did not.
    pub reversals_reached: f32,
    /// See `reversals_reached`.
    pub reversals_failed: f32,
    /// Agent-agent overlap counts (each overlap counted for both agents, as #col) where
    /// at least one of the two is within 0.15 of its own goal, per episode.
    pub agent_col_at_goal: f32,
    /// Agent-agent overlaps with neither agent near its goal, per episode.
    pub agent_col_en_route: f32,
    /// Agent-obstacle overlap steps per episode.
    pub obstacle_col: f32,
    /// Of those: steps where the agent was within 0.15 of its own goal.
    pub obstacle_col_at_goal: f32,
    /// Overlaps (agent and obstacle, as #col) per episode after each of the first 5 steps.
    pub col_by_early_step: [f32; 5],
}

/// Runs the diagnosis of `model` in `env` over `episodes` episodes.
pub fn diagnose(
    model: &Model,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
    shield: Option<ShieldConfig>,
) -> Result<Diagnosis, String> {
    let _flush = policy::fpmode::FlushGuard::new();
    if !model.uses_graph() {
        return Err("diagnose reads the GNN's layers: the checkpoint holds an RMAPPO (MLP) network".into());
    }
    let (n, t_len) = (env.agents, env.episode_len);
    let world_seed = seed.wrapping_add(EVAL_SEED_OFFSET);
    let mut col = Collector::new(env, world_seed, episodes, model)?;
    col.set_shield(shield)?;
    let ro = col.collect(model, seed, t_len, false, true, threads);
    // Sampled actions on the same episodes (fresh worlds: same starts).
    let mut col_s = Collector::new(env, world_seed, episodes, model)?;
    let ro_s = col_s.collect(model, seed, t_len, false, false, threads);
    let mut d = Diagnosis {
        agents: n,
        obstacles: (env.obstacles_min, env.obstacles_max),
        spawn_scale: env.spawn_scale,
        episodes,
        shield: shield.is_some(),
        ..Default::default()
    };
    let ok = |r: &Rollout| 100.0 * r.episodes.iter().filter(|e| e.success).count() as f32 / episodes as f32;
    d.success_greedy = ok(&ro);
    d.success_sampled = ok(&ro_s);
    d.col_per_agent = ro.episodes.iter().map(|e| e.col).sum::<f32>() / (episodes * n) as f32;

    // Degrees, per agent-step.
    let (mut deg, mut deg_a, mut deg_g, mut deg_o) = (vec![], vec![], vec![], vec![]);
    let mut degree_of = vec![0usize; episodes * t_len * n]; // instance-major (t * C + w) * n + i
    for w in 0..episodes {
        for t in 0..t_len {
            let (g, lw) = ro.graph_of(w, t);
            for i in 0..n {
                let r = lw * n + i;
                let (a, b) = (g.offsets[r] as usize, g.offsets[r + 1] as usize);
                let cnt = |ty: u8| g.src_type[a..b].iter().filter(|&&x| x == ty).count() as f32;
                deg.push((b - a) as f32);
                deg_a.push(cnt(TYPE_AGENT));
                deg_g.push(cnt(TYPE_GOAL));
                deg_o.push(cnt(TYPE_OBSTACLE));
                degree_of[(t * episodes + w) * n + i] = b - a;
            }
        }
    }
    d.degree = Dist::of(deg);
    d.degree_agents = Dist::of(deg_a);
    d.degree_goals = Dist::of(deg_g);
    d.degree_obstacles = Dist::of(deg_o);

    // Replay the greedy episodes through the actor in one batched pass: T steps of C = episodes worlds.
    let od = ro.obs_dim;
    let s_n = t_len * episodes;
    let mut obs = vec![0.0f32; s_n * n * od];
    let mut graph = GraphBatch::with_shape(0, n);
    let mut reset = vec![false; s_n];
    for t in 0..t_len {
        for w in 0..episodes {
            let (e, s) = (w * t_len + t, t * episodes + w);
            obs[s * n * od..(s + 1) * n * od].copy_from_slice(&ro.obs[e * n * od..(e + 1) * n * od]);
            reset[s] = ro.starts[e];
            let (g, lw) = ro.graph_of(w, t);
            graph.append_instance(g, lw);
        }
    }
    let h0 = vec![0.0f32; episodes * n * model.hidden()];
    let x = SeqInput { t: t_len, c: episodes, n, obs: &obs, graph: Some(&graph), reset: &reset, h0: &h0 };
    x.validate(&model.cfg, false)?;
    let mut cache = ActorCache::default();
    model.actor.forward(&model.actor_params, &mut cache, &x);
    // The replay is the rollout's computation: its argmax must be the actions taken
    // (under the shield: wherever the shield kept it, which is most steps).
    let logits = cache.logits();
    let mut kept = 0usize;
    for t in 0..t_len {
        for w in 0..episodes {
            for i in 0..n {
                let r = (t * episodes + w) * n + i;
                let (a, _) = policy::categorical::greedy(&logits[r * NUM_ACTIONS..(r + 1) * NUM_ACTIONS]);
                let taken = ro.actions[(w * t_len + t) * n + i] as usize;
                kept += usize::from(a == taken);
                if a != taken && shield.is_none() {
                    return Err(format!(
                        "internal: the replayed actor chose action {a}, the rollout {taken} (world {w}, step {t}, agent {i})"
                    ));
                }
            }
        }
    }
    if kept * 2 < s_n * n {
        return Err(format!("internal: the replayed actor agrees with {kept} of {} shielded actions", s_n * n));
    }
    let hx = model.cfg.gnn_hidden;
    let rows = s_n * n;
    let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
    for l in 0..=model.cfg.gnn_layers {
        let h = cache.gnn_layer(l);
        d.layer_norm.push((0..rows).map(|r| norm(&h[r * hx..(r + 1) * hx])).sum::<f32>() / rows as f32);
    }
    let h0l = cache.gnn_layer(0);
    let mut sums = vec![0.0f32; DEGREE_BUCKETS.len()];
    let mut counts = vec![0usize; DEGREE_BUCKETS.len()];
    for (r, &dg) in degree_of.iter().enumerate() {
        let b = DEGREE_BUCKETS.iter().rposition(|&lo| dg >= lo).unwrap_or(0);
        sums[b] += norm(&h0l[r * hx..(r + 1) * hx]);
        counts[b] += 1;
    }
    d.layer0_norm_by_degree =
        sums.iter().zip(&counts).map(|(s, &c)| if c > 0 { s / c as f32 } else { f32::NAN }).collect();
    d.steps_by_degree = counts;
    let xl = cache.gnn_layer(model.cfg.gnn_layers);
    d.xagg_over_obs =
        (0..rows).map(|r| norm(&xl[r * hx..(r + 1) * hx]) / norm(&obs[r * od..(r + 1) * od]).max(1e-6)).sum::<f32>()
            / rows as f32;

    // Episodes: per-agent outcomes and collisions, from the observations (positions
    // before each step) and the worlds' final state (after the last step).
    let (mut failed, mut hovered, mut near_goal, mut near_obs, mut far) = (0usize, 0, 0, 0, 0);
    let (mut all_near_goal, mut all_near_obs) = (0usize, 0usize);
    let (mut rev_ok, mut n_ok, mut rev_bad) = (0usize, 0usize, 0usize);
    let (mut col_goal, mut col_route, mut col_obs, mut col_obs_goal) = (0usize, 0usize, 0usize, 0usize);
    let mut early = [0.0f32; 5];
    let r_agent = col.shards[0].env.world(0).agent_radius;
    let r_ent = world_server::physics::ENTITY_RADIUS;
    for w in 0..episodes {
        let (s, lw) = ro.locate(w);
        let venv = &col.shards[s].env;
        let view = venv.world(lw);
        let reach = venv.first_reach(lw);
        // positions p[t][i] for t = 0..=T (t = T: final state) and goals
        let pos = |t: usize, i: usize| -> (f32, f32) {
            if t < t_len {
                let o = &ro.obs[((w * t_len + t) * n + i) * od..];
                (o[2], o[3])
            } else {
                (view.pos_x[i], view.pos_y[i])
            }
        };
        let goal = |i: usize| (view.goal_x[i], view.goal_y[i]);
        let dist = |a: (f32, f32), b: (f32, f32)| ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
        let (ox, oy) = (view.obstacle_x, view.obstacle_y);
        for i in 0..n {
            let g = goal(i);
            let gg = (0..n).any(|j| j != i && dist(g, goal(j)) < 0.15);
            let go = ox.iter().zip(oy).any(|(&x, &y)| dist(g, (x, y)) < 0.15);
            all_near_goal += gg as usize;
            all_near_obs += go as usize;
            let acts: Vec<u8> = (0..t_len).map(|t| ro.actions[(w * t_len + t) * n + i]).collect();
            let revs = acts.windows(2).filter(|p| matches!((p[0], p[1]), (1, 2) | (2, 1) | (3, 4) | (4, 3))).count();
            if reach[i] > 0 {
                rev_ok += revs;
                n_ok += 1;
                continue;
            }
            failed += 1;
            rev_bad += revs;
            let min_d = (0..=t_len).map(|t| dist(pos(t, i), g)).fold(f32::INFINITY, f32::min);
            hovered += (min_d < 0.1) as usize;
            near_goal += gg as usize;
            near_obs += go as usize;
            far += (dist(pos(t_len, i), g) > 0.3) as usize;
        }
        // Overlaps after each step t = 0..T-1 are the positions at t + 1.
        for t in 1..=t_len {
            for i in 0..n {
                let pi = pos(t, i);
                let near_i = dist(pi, goal(i)) < 0.15;
                for j in 0..n {
                    if j != i && dist(pi, pos(t, j)) < 2.0 * r_agent {
                        let near_j = dist(pos(t, j), goal(j)) < 0.15;
                        if near_i || near_j {
                            col_goal += 1;
                        } else {
                            col_route += 1;
                        }
                    }
                }
                let on_obstacle = ox.iter().zip(oy).any(|(&x, &y)| dist(pi, (x, y)) < r_agent + r_ent);
                if t <= 5 {
                    let agents_here = (0..n).filter(|&j| j != i && dist(pi, pos(t, j)) < 2.0 * r_agent).count();
                    early[t - 1] += (agents_here + on_obstacle as usize) as f32;
                }
                col_obs += on_obstacle as usize;
                col_obs_goal += (on_obstacle && near_i) as usize;
            }
        }
    }
    let e = episodes as f32;
    let frac = |k: usize| if failed > 0 { k as f32 / failed as f32 } else { 0.0 };
    d.failed_agents_per_episode = failed as f32 / e;
    d.failed_hovered = frac(hovered);
    d.failed_goal_near_goal = frac(near_goal);
    d.failed_goal_near_obstacle = frac(near_obs);
    d.failed_far = frac(far);
    d.all_goal_near_goal = all_near_goal as f32 / (episodes * n) as f32;
    d.all_goal_near_obstacle = all_near_obs as f32 / (episodes * n) as f32;
    d.reversals_reached = rev_ok as f32 / n_ok.max(1) as f32;
    d.reversals_failed = if failed > 0 { rev_bad as f32 / failed as f32 } else { 0.0 };
    d.agent_col_at_goal = col_goal as f32 / e;
    d.agent_col_en_route = col_route as f32 / e;
    d.obstacle_col = col_obs as f32 / e;
    d.obstacle_col_at_goal = col_obs_goal as f32 / e;
    d.col_by_early_step = early.map(|c| c / e);
    // Our count of overlaps must be the world's #col.
    let world_col: f32 = ro.episodes.iter().map(|m| m.col).sum::<f32>() / e;
    let ours = d.agent_col_at_goal + d.agent_col_en_route + d.obstacle_col;
    if (world_col - ours).abs() > 1e-3 * world_col.max(1.0) {
        return Err(format!("internal: overlaps counted from positions {ours} != the world's #col {world_col}"));
    }
    Ok(d)
}

/// The diagnoses of several settings as a text table (one column per setting).
pub fn table(ds: &[Diagnosis]) -> String {
    let mut out = String::new();
    let head: Vec<String> =
        ds.iter().map(|d| format!("m={} M={}..{}", d.agents, d.obstacles.0, d.obstacles.1)).collect();
    out += &format!("{:<44}", "");
    for h in &head {
        out += &format!(" {h:>14}");
    }
    out.push('\n');
    let mut row = |name: &str, f: &dyn Fn(&Diagnosis) -> String| {
        out += &format!("{name:<44}");
        for d in ds {
            out += &format!(" {:>14}", f(d));
        }
        out.push('\n');
    };
    row("S% greedy", &|d| format!("{:.0}", d.success_greedy));
    row("S% sampled", &|d| format!("{:.0}", d.success_sampled));
    row("#col per agent", &|d| format!("{:.2}", d.col_per_agent));
    row("in-degree mean / p95 (all)", &|d| format!("{:.1} / {:.0}", d.degree.mean, d.degree.p95));
    row("  from agents", &|d| format!("{:.1} / {:.0}", d.degree_agents.mean, d.degree_agents.p95));
    row("  from goals", &|d| format!("{:.1} / {:.0}", d.degree_goals.mean, d.degree_goals.p95));
    row("  from obstacles", &|d| format!("{:.1} / {:.0}", d.degree_obstacles.mean, d.degree_obstacles.p95));
    let layers = ds.first().map(|d| d.layer_norm.len()).unwrap_or(0);
    for l in 0..layers {
        row(&format!("|h{l}| mean"), &|d| format!("{:.2}", d.layer_norm[l]));
    }
    for (b, lo) in DEGREE_BUCKETS.iter().enumerate() {
        let hi = DEGREE_BUCKETS.get(b + 1).map(|h| format!("{}", h - 1)).unwrap_or("+".into());
        row(&format!("|h0| at in-degree {lo}..{hi} (agent-steps)"), &|d| {
            if d.steps_by_degree[b] == 0 {
                "-".into()
            } else {
                format!("{:.1} ({})", d.layer0_norm_by_degree[b], d.steps_by_degree[b])
            }
        });
    }
    row("|x_agg| / |o_i| in the actor input", &|d| format!("{:.2}", d.xagg_over_obs));
    row("failed agents per episode", &|d| format!("{:.2}", d.failed_agents_per_episode));
    row("  of them: came within 0.1 of the goal", &|d| format!("{:.0}%", 100.0 * d.failed_hovered));
    row("  goal within 0.15 of another goal", &|d| {
        format!("{:.0}% ({:.0}%)", 100.0 * d.failed_goal_near_goal, 100.0 * d.all_goal_near_goal)
    });
    row("  goal within 0.15 of an obstacle", &|d| {
        format!("{:.0}% ({:.0}%)", 100.0 * d.failed_goal_near_obstacle, 100.0 * d.all_goal_near_obstacle)
    });
    row("  ended farther than 0.3", &|d| format!("{:.0}%", 100.0 * d.failed_far));
    row("action reversals per agent: reached / failed", &|d| {
        format!("{:.1} / {:.1}", d.reversals_reached, d.reversals_failed)
    });
    row("agent overlaps per episode: near a goal", &|d| format!("{:.1}", d.agent_col_at_goal));
    row("  en route", &|d| format!("{:.1}", d.agent_col_en_route));
    row("obstacle overlaps per episode", &|d| format!("{:.1}", d.obstacle_col));
    row("  of them near the agent's goal", &|d| format!("{:.1}", d.obstacle_col_at_goal));
    row("overlaps in steps 1-5 (of #col)", &|d| format!("{:.1}", d.col_by_early_step.iter().sum::<f32>()));
    out += "(in parentheses: the same share over all agents' goals)\n";
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ObsSource;
    use world_server::Task;

    #[test]
    fn a_shielded_diagnosis_measures_the_shields_episodes() {
        // A fresh actor with its head scaled up: reckless greedy agents that collide.
        let mut model = Model::new(policy::ModelConfig::default(), ObsSource::Graph, 5).unwrap();
        let r = policy::Actor::new(&model.cfg).layout().get("head.weight").unwrap().range();
        model.actor_params[r].iter_mut().for_each(|x| *x *= 100.0);
        let env = EnvConfig::new(Task::Target, 10, 3);
        let bare = diagnose(&model, &env, 20, 1, 1, None).unwrap();
        let shielded = diagnose(&model, &env, 20, 1, 1, Some(ShieldConfig::default())).unwrap();
        assert!(!bare.shield && shielded.shield);
        // Its collisions are the shielded evaluation's, not the policy's own.
        let eval = crate::eval::evaluate_shielded(&model, &env, 20, 1, 1, Some(ShieldConfig::default())).unwrap();
        assert!((shielded.col_per_agent - eval.col / 10.0).abs() < 1e-4, "{} vs {}", shielded.col_per_agent, eval.col);
        assert!(shielded.col_per_agent < bare.col_per_agent, "{} vs {}", shielded.col_per_agent, bare.col_per_agent);
        // The sampled run is unshielded: the same on both.
        assert_eq!(shielded.success_sampled, bare.success_sampled);
    }
}
