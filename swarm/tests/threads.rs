//! Roles as threads over the iceoryx2 transport with `local` services: the
//! message flow end to end, and the world's no-op for an agent that vanished,
//! then its rejoin.

use std::thread;
use std::time::Duration;

use shm_types::payload::*;
use swarm::sensing::WorldSnapshot;
use swarm::toy::{reference_actions, ToyBrain, ToyWorld};
use swarm::*;

fn unique(tag: &str) -> String {
    format!("t{}{tag}{}", std::process::id(), rand_suffix())
}

fn rand_suffix() -> u32 {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    N.fetch_add(1, Ordering::Relaxed)
}

fn snapshots(sim: &ToyWorld) -> Vec<WorldSnapshot> {
    (0..sim.worlds())
        .map(|w| {
            let mut s = WorldSnapshot::default();
            sim.snapshot(w, &mut s);
            s
        })
        .collect()
}

/// Every transition's actions equal the centrally computed toy brain on the
/// same states (a mirror of the toy worlds stepped with the swarm's actions),
/// with the weights of that episode: sensor packets, every message round,
/// actions, transitions, metrics and weights all flowed; no agent was handed
/// anything beyond its sensing radius. Generic over the transport.
fn flow<T: Transport + Default + 'static>(rounds: usize, agents: usize, worlds: usize, scale: f32) -> Vec<AgentReport> {
    let run = unique("flow");
    let (episodes, len, obstacles) = (3u64, 6usize, 2usize);
    let biases = [[0.0f32, 0.0], [3.0, 0.0], [0.0, -3.0]];

    let wrun = run.clone();
    let world = thread::spawn(move || {
        let mut sim = ToyWorld::new(worlds, agents, obstacles, len, 7).with_scale(scale);
        let mut cfg = WorldConfig::new(&wrun, episodes);
        cfg.sync_weights = true;
        cfg.step_deadline = Duration::from_secs(5);
        cfg.weights_timeout = Duration::from_secs(20);
        run_world_server(&T::default(), &cfg, &mut sim)
    });
    let agent_threads: Vec<_> = (0..agents)
        .map(|i| {
            let r = run.clone();
            thread::spawn(move || {
                let mut cfg = AgentConfig::new(&r, i);
                cfg.message_deadline = Duration::from_secs(5);
                run_agent(&T::default(), &cfg, &mut ToyBrain::new(rounds))
            })
        })
        .collect();

    let mut mirror = ToyWorld::new(worlds, agents, obstacles, len, 7).with_scale(scale);
    let mut rewards = vec![0.0; worlds * agents];
    let mut col = TrainerLink::connect(&T::default(), &run, Duration::from_secs(20)).unwrap();
    assert_eq!(col.shape().agents, agents);
    col.publish_weights(1, &biases[0]).unwrap();
    let mut checked = 0;
    let mut episode_seen = 0;
    let mut last_step_metrics = 0u64;
    while episode_seen < episodes {
        let mut last = None;
        let got = col
            .recv_transition(Duration::from_secs(20), |h, rows| {
                assert_eq!(rows.len(), worlds);
                assert_eq!(h.weights_version, h.episode, "episode {} used weights v{}", h.episode, h.weights_version);
                if h.step == 0 {
                    mirror.reset(h.episode);
                }
                let bias = biases[(h.episode - 1) as usize];
                let want = reference_actions(1.0, rounds, bias, &snapshots(&mirror));
                let acts: Vec<u32> = rows.iter().flat_map(|r| r.action[..agents].to_vec()).collect();
                mirror.step(&acts, &mut rewards);
                for (w, row) in rows.iter().enumerate() {
                    for i in 0..agents {
                        assert_eq!(row.acted[i], 1, "agent {i} did not act at {h:?}");
                        assert_eq!(
                            row.action[i],
                            want[w * agents + i].action,
                            "action of agent {i} world {w} at {h:?}"
                        );
                        assert_eq!(row.logp[i], want[w * agents + i].logp, "logp of agent {i} world {w}");
                        assert_eq!(row.reward[i], rewards[w * agents + i], "reward of agent {i} world {w}");
                    }
                }
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    last = Some(h.episode);
                    assert_eq!(h.metrics.episode, h.episode);
                    assert_eq!(h.metrics.agents as usize, agents);
                    last_step_metrics += 1;
                } else {
                    assert_eq!(h.metrics, EpisodeMetrics::default());
                }
            })
            .unwrap();
        assert!(got, "no transition within the deadline");
        checked += 1;
        if let Some(e) = last {
            episode_seen = e;
            if e < episodes {
                col.publish_weights(e + 1, &biases[e as usize]).unwrap();
            }
        }
    }
    assert_eq!(checked, episodes as usize * len);
    let report = world.join().unwrap().unwrap();
    assert_eq!(report.steps, episodes * len as u64);
    assert_eq!(report.complete_steps, report.steps);
    assert!(report.faults.is_empty(), "{:?}", report.faults);
    assert_eq!(report.rounds_us.len(), rounds);
    assert_eq!(report.episodes.len(), episodes as usize);
    let mut reports = Vec::new();
    for a in agent_threads {
        let r = a.join().unwrap().unwrap();
        assert_eq!(r.exit, Some(AgentExit::Shutdown));
        assert!(r.max_sensed_distance < 1.0, "an agent was handed something {} away", r.max_sensed_distance);
        assert_eq!(r.steps, episodes * len as u64);
        assert_eq!(r.weights_version, episodes);
        assert_eq!(r.missing_messages, 0);
        // Each round an agent waited in counts once; every further sleep is a wake-up
        // that still found a message missing.
        assert!(r.rounds_waited <= r.steps * rounds as u64, "{r:?}");
        assert!(r.message_waits >= r.rounds_waited, "{r:?}");
        if rounds == 0 {
            assert_eq!(r.message_waits, 0, "{r:?}");
        }
        reports.push(r);
    }
    // Every episode's metrics came with its last transition (the `world/metrics`
    // samples can be gone once the world server dropped its publisher).
    assert_eq!(last_step_metrics, episodes);
    while let Some(m) = col.try_recv_metrics().unwrap() {
        assert_eq!(m.agents as usize, agents);
    }
    reports
}

#[test]
fn messages_flow_with_two_rounds() {
    flow::<Local>(2, 4, 3, 1.0);
}

#[test]
fn messages_flow_with_three_rounds_and_many_agents() {
    flow::<Local>(3, 9, 2, 1.0);
}

#[test]
fn messages_flow_in_a_spread_out_swarm_of_thirty_agents() {
    // The density of 3 agents in [-1, 1]^2: each agent senses a few others only.
    flow::<Local>(2, 30, 1, (30.0f32 / 3.0).sqrt());
}

#[test]
fn acting_on_the_packet_alone_works() {
    flow::<Local>(0, 2, 1, 1.0);
}

/// `Local`, except that agent 0 never wakes the agents it writes messages for:
/// every wake-up it owes is lost.
#[derive(Default)]
struct MuteAgentZero(Local);

/// An agent port that forwards everything, but drops its message notifications if `mute`.
struct MaybeMute<P> {
    port: P,
    mute: bool,
}

impl Transport for MuteAgentZero {
    type World = <Local as Transport>::World;
    type Agent = MaybeMute<<Local as Transport>::Agent>;
    type Trainer = <Local as Transport>::Trainer;
    fn world(&self, run: &str, shape: RunShape) -> Result<Self::World, String> {
        self.0.world(run, shape)
    }
    fn agent(&self, run: &str, agent: usize) -> Result<Self::Agent, transport::OpenError> {
        Ok(MaybeMute { port: self.0.agent(run, agent)?, mute: agent == 0 })
    }
    fn trainer(&self, run: &str) -> Result<Self::Trainer, transport::OpenError> {
        self.0.trainer(run)
    }
}

impl<P: transport::AgentPort> transport::AgentPort for MaybeMute<P> {
    fn shape(&self) -> RunShape {
        self.port.shape()
    }
    fn take_senses(&mut self, f: &mut dyn FnMut(&SensesHeader, &[SenseItem])) -> Result<bool, String> {
        self.port.take_senses(f)
    }
    fn write_messages(&mut self, slots: &[BoardSlot]) -> Result<(), String> {
        self.port.write_messages(slots)
    }
    fn notify(&mut self, to: &[u16], episode: u64, step: u32, round: usize) -> Result<(), String> {
        if self.mute {
            return Ok(());
        }
        self.port.notify(to, episode, step, round)
    }
    fn announce_wait(&mut self, episode: u64, step: u32, round: usize, beacons: bool, missing: &[u16]) {
        self.port.announce_wait(episode, step, round, beacons, missing)
    }
    fn read_message(&mut self, from: usize, gen: u32, world: usize, round: usize) -> Result<BoardSlot, String> {
        self.port.read_message(from, gen, world, round)
    }
    fn generation(&self) -> u32 {
        self.port.generation()
    }
    fn open_peers(&mut self) {
        self.port.open_peers()
    }
    fn send_action(&mut self, header: &ActionHeader, rows: &[ActionRow]) -> Result<(), String> {
        self.port.send_action(header, rows)
    }
    fn take_weights(&mut self, have: u64, buf: &mut Vec<f32>) -> Result<Option<WeightsHeader>, String> {
        self.port.take_weights(have, buf)
    }
    fn wait(&mut self, timeout: Duration) -> Result<bool, String> {
        self.port.wait(timeout)
    }
    fn world_liveness(&mut self) -> Liveness {
        self.port.world_liveness()
    }
}

/// Lost wake-ups cost a nap, not the message deadline: with agent 0's
/// notifications all dropped, every step still completes with every message
/// in (`flow` checks the actions, no faults, no missing message, within its 5 s
/// deadlines per step), and the agents that waited for agent 0 report the
/// wake-ups that did not come.
#[test]
fn lost_wakeups_cost_a_nap_not_the_deadline() {
    let reports = flow::<MuteAgentZero>(2, 4, 3, 1.0);
    let lost: u64 = reports.iter().map(|r| r.lost_wakeups).sum();
    assert!(lost > 0, "no agent noticed agent 0's missing wake-ups: {reports:?}");
}

/// Agent 2 vanishes mid-episode: the world reports it, fills no-ops, the
/// others keep acting; a new agent 2 rejoins and acts again.
#[test]
fn vanished_agent_gets_noops_until_it_rejoins() {
    let run = unique("dead");
    let (agents, worlds, len, episodes) = (3usize, 2usize, 10usize, 3u64);
    let wrun = run.clone();
    let world = thread::spawn(move || {
        let mut sim = ToyWorld::new(worlds, agents, 1, len, 3);
        let mut cfg = WorldConfig::new(&wrun, episodes);
        cfg.sync_weights = true;
        // Generous margins (a shared CI machine): the live agents give up on agent 2's
        // messages after 400 ms and must still act within the world's 1 s.
        cfg.step_deadline = Duration::from_millis(1000);
        run_world_server(&Local::new(), &cfg, &mut sim)
    });
    let spawn_agent = |i: usize, max_steps: Option<u64>| {
        let r = run.clone();
        thread::spawn(move || {
            let mut cfg = AgentConfig::new(&r, i);
            cfg.message_deadline = Duration::from_millis(400);
            cfg.max_steps = max_steps;
            run_agent(&Local::new(), &cfg, &mut ToyBrain::new(2))
        })
    };
    let a0 = spawn_agent(0, None);
    let a1 = spawn_agent(1, None);
    let a2 = spawn_agent(2, Some(4));
    let mut col = TrainerLink::connect(&Local::new(), &run, Duration::from_secs(20)).unwrap();
    col.publish_weights(1, &[0.0, 0.0]).unwrap();
    let mut acted: Vec<[u8; 3]> = Vec::new();
    let mut replacement = None;
    let mut done = 0;
    while done < episodes {
        let mut last = None;
        assert!(col
            .recv_transition(Duration::from_secs(20), |h, rows| {
                for row in rows {
                    assert_eq!(row.acted[0] & row.acted[1], 1, "live agents must keep acting ({h:?})");
                    if row.acted[2] == 0 {
                        assert_eq!(row.action[2], NOOP_ACTION);
                    }
                }
                acted.push([rows[0].acted[0], rows[0].acted[1], rows[0].acted[2]]);
                if h.flags & TRANSITION_LAST_STEP != 0 {
                    last = Some(h.episode);
                }
            })
            .unwrap());
        if let Some(e) = last {
            done = e;
            if e == 1 {
                assert_eq!(a2.is_finished(), true, "agent 2 should have left after 4 steps");
                replacement = Some(spawn_agent(2, None));
                thread::sleep(Duration::from_millis(300));
            }
            if e < episodes {
                col.publish_weights(e + 1, &[0.0, 0.0]).unwrap();
            }
        }
    }
    let report = world.join().unwrap().unwrap();
    let a2 = a2.join().unwrap().unwrap();
    assert_eq!(a2.exit, Some(AgentExit::StepLimit));
    // Steps 0..4 with agent 2, then no-ops, then it is back for the last episode.
    assert_eq!(acted[..4].iter().filter(|a| a[2] == 1).count(), 4);
    assert!(acted[4..len].iter().all(|a| a[2] == 0), "{acted:?}");
    assert!(acted[2 * len..].iter().all(|a| a[2] == 1), "rejoined agent must act in episode 3: {acted:?}");
    let kinds: Vec<_> = report.faults.iter().map(|f| (f.agent, f.kind)).collect();
    assert_eq!(kinds.first(), Some(&(2, "missed-deadline")), "{kinds:?}");
    assert!(kinds.contains(&(2, "rejoined")), "{kinds:?}");
    assert!(report.noop_fills >= (len as u64 - 4) * worlds as u64);
    for a in [a0, a1, replacement.unwrap()] {
        let r = a.join().unwrap().unwrap();
        assert_eq!(r.exit, Some(AgentExit::Shutdown));
        // Giving up on a message means having slept until the deadline in that round.
        if r.missing_messages > 0 {
            assert!(r.rounds_waited >= 1 && r.message_waits >= r.rounds_waited, "{r:?}");
        }
    }
}
