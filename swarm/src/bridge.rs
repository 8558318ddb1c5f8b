//! Swarms on several hosts joined over zenoh (`swarm bridge`): one bridge
//! process per host forwards only what crosses the host boundary; on every
//! host the processes still talk iceoryx2 shared memory and know nothing of
//! the other hosts.
//!
//! The world host runs the world server (and the trainer); every other host
//! runs its bridge and its agents. What crosses, as zenoh samples of plain
//! bytes (`informarl/{run}/...`):
//!
//! | key | from -> to | what |
//! | --- | --- | --- |
//! | `senses/{j}` | world host -> j's host | agent j's sensor packet (the latest again after 500 ms without a newer one) |
//! | `actions` | agent host -> world host | a remote agent's actions (or join) |
//! | `board/{j}` | j's host -> hosts of agents that sense j | one board slot of agent j (world, round) |
//! | `weights` | world host -> agent hosts | the trainer's weights (the latest again every 500 ms) |
//! | `ping` / `pong` | world host <-> agent host | the bridge's round trip (latency across hosts is a round trip: the hosts' clocks differ) |
//! | `bye` | world host -> agent hosts | the world server has gone |
//!
//! On an agent host the bridge creates the run's services (a proxy of the
//! world: the local agents open them as usual) and writes the boards of the
//! remote agents; on the world host it writes the boards of the remote agents
//! (generation 0, created by the world) and publishes their actions. Board
//! generations are per host: a bridge reports its local agents' actions with
//! generation 0 (its proxy board on the other host) and hands its local
//! agents packets with the generations of its own host.
//!
//! Faults: a remote agent that dies misses the world's deadline like a local
//! one; a bridge that dies takes its host's agents with it for the world
//! (no-ops until they answer again), and the agents of its host see their
//! world (the bridge's proxy) gone and leave.
//!
//! Two threads per bridge, each with its own iceoryx2 node (ports are not
//! thread-safe): `out` waits on iceoryx2 wake-ups and publishes to zenoh,
//! `in` waits on the zenoh subscriber and writes into iceoryx2.

use core::time::Duration;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use bytemuck::{Pod, Zeroable};
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::reader::EntryHandle;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::writer::EntryHandleMut;
use iceoryx2::prelude::{ipc, WaitSetBuilder};
use shm_types::payload::*;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::iox::*;
use crate::runtime::{termination_requested, Deadline, Liveness, Run};
use crate::stats::Percentiles;
use crate::transport::TrainerPort;
use crate::transport::{RunShape, WorldPort};

type S = ipc::Service;

/// Settings of one bridge.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Run name.
    pub run: String,
    /// This host's tag (`INFORMARL_HOST` of its processes); None for the world
    /// host when it has no tag.
    pub host: Option<String>,
    /// Whether the world server runs on this host.
    pub world_host: bool,
    /// The agents that run on this host.
    pub local: Vec<usize>,
    /// The run's shape (an agent host creates the services; the world host checks it).
    pub shape: RunShape,
    /// Zenoh endpoints to listen on (e.g. `tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    pub connect: Vec<String>,
    /// Give up when the other side has not answered for this long.
    pub peer_timeout: Duration,
}

/// What a bridge measured.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BridgeReport {
    /// Round trips to the other host's bridge (us), world host only.
    pub rtt_us: Percentiles,
    /// Samples sent over zenoh.
    pub sent: u64,
    /// Samples received over zenoh.
    pub received: u64,
    /// Why it ended.
    pub exit: String,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct SlotWire {
    agent: u32,
    world: u32,
    slot: BoardSlot,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Ping {
    seq: u64,
    sent_ns: u64,
}

fn keys(run: &str) -> impl Fn(&str) -> String + '_ {
    move |k| format!("informarl/{run}/{k}")
}

/// How often the world host's bridge sends the latest weights again (see the out loop).
const WEIGHTS_RESEND: Duration = Duration::from_millis(500);

/// After how long without a newer one the world host's bridge sends a remote
/// agent's latest sensor packet again (see the out loop).
const SENSES_RESEND: Duration = Duration::from_millis(500);

/// The latest bytes put on one key, to put again after a while without a newer
/// put: a zenoh put reaches only the subscribers of that moment.
#[derive(Default)]
struct Latest(Option<(Vec<u8>, Instant)>);

impl Latest {
    /// Remembers `bytes`, just put.
    fn sent(&mut self, bytes: Vec<u8>) {
        self.0 = Some((bytes, Instant::now()));
    }

    /// The bytes to put again, if `period` has passed since they were last put
    /// (which then counts as now).
    fn due(&mut self, period: Duration) -> Option<Vec<u8>> {
        let (bytes, at) = self.0.as_mut()?;
        if at.elapsed() < period {
            return None;
        }
        *at = Instant::now();
        Some(bytes.clone())
    }
}

fn ser<H: Pod, R: Pod>(h: &H, rows: &[R]) -> Vec<u8> {
    let mut v = Vec::with_capacity(core::mem::size_of::<H>() + core::mem::size_of_val(rows));
    v.extend_from_slice(bytemuck::bytes_of(h));
    v.extend_from_slice(bytemuck::cast_slice(rows));
    v
}

fn de<H: Pod, R: Pod>(b: &[u8]) -> Option<(H, Vec<R>)> {
    let hs = core::mem::size_of::<H>();
    let rs = core::mem::size_of::<R>().max(1);
    if b.len() < hs || (b.len() - hs) % rs != 0 {
        return None;
    }
    let h = bytemuck::pod_read_unaligned::<H>(&b[..hs]);
    let rows = b[hs..].chunks_exact(rs).map(bytemuck::pod_read_unaligned::<R>).collect();
    Some((h, rows))
}

fn zconfig(cfg: &BridgeConfig) -> Result<zenoh::Config, String> {
    let mut z = zenoh::Config::default();
    let set =
        |z: &mut zenoh::Config, k: &str, v: String| z.insert_json5(k, &v).map_err(|e| format!("zenoh config {k}: {e}"));
    set(&mut z, "mode", "\"peer\"".into())?;
    // Only the endpoints given: no multicast scouting of other machines' sessions.
    set(&mut z, "scouting/multicast/enabled", "false".into())?;
    let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","));
    set(&mut z, "listen/endpoints", list(&cfg.listen))?;
    set(&mut z, "connect/endpoints", list(&cfg.connect))?;
    Ok(z)
}

/// Every sample a bridge sends goes out here, with `Block` congestion control rather
/// than zenoh's default `Drop`: nothing but the weights is ever sent twice, so a sample
/// dropped from a full queue would cost a step's whole deadline.
fn put_sample(session: &zenoh::Session, key: String, bytes: Vec<u8>) -> Result<(), String> {
    session.put(key, bytes).congestion_control(CongestionControl::Block).wait().map_err(|e| format!("zenoh put: {e}"))
}

/// Runs one bridge until the world server has gone (world host), the world
/// host's bridge says so or stops answering (agent host), or SIGTERM/SIGINT.
pub fn run_bridge(cfg: &BridgeConfig) -> Result<BridgeReport, String> {
    let run = Run::on_host(&cfg.run, cfg.host.as_deref())?;
    let n = cfg.shape.agents;
    if let Some(&i) = cfg.local.iter().find(|&&i| i >= n) {
        return Err(format!("local agents: {i} is out of range for {n} agents"));
    }
    let session = zenoh::open(zconfig(cfg)?).wait().map_err(|e| format!("opening the zenoh session: {e}"))?;
    let k = keys(&cfg.run);
    // Not this session's own samples.
    let sub = session
        .declare_subscriber(k("**"))
        .allowed_origin(zenoh::sample::Locality::Remote)
        .wait()
        .map_err(|e| format!("zenoh subscriber: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let rtt = Arc::new(Mutex::new(Vec::<f64>::new()));
    let local_gen: Arc<Mutex<Vec<u32>>> = Arc::new(Mutex::new(vec![0; n]));
    let is_local: Vec<bool> = (0..n).map(|i| cfg.local.contains(&i)).collect();

    // An agent host creates the run's services before anything else opens them;
    // the world host's bridge waits for the world server to have created them.
    let proxy = if cfg.world_host {
        let until = Deadline::after(cfg.peer_timeout);
        let probe = run.node::<S>(&format!("{}/bridge/probe", run.names.prefix()))?;
        loop {
            let f = ps!(probe, run.names.actions(), [ActionRow], ActionHeader).open();
            match f {
                Ok(f) => {
                    let have = read_shape(&f)?;
                    if have != cfg.shape {
                        return Err(format!("the world serves {have:?}, the bridge was told {:?}", cfg.shape));
                    }
                    // The agents' services exist before `world/actions`; the wake-ups last of all.
                    if open_event(&probe, &run.names.trainer_wake()).is_ok() {
                        break;
                    }
                }
                Err(_) if until.remaining().is_some() && !termination_requested() => {}
                Err(x) => return Err(format!("bridge: no world server of run {:?} here: {x:?}", cfg.run)),
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    } else {
        Some(IoxWorld::<S>::create_with(run.clone(), cfg.shape)?)
    };
    let last_heard = Arc::new(Mutex::new(Instant::now()));

    let out = {
        let (session, stop, cfg, run, is_local, local_gen, last_heard) = (
            session.clone(),
            stop.clone(),
            cfg.clone(),
            run.clone(),
            is_local.clone(),
            local_gen.clone(),
            last_heard.clone(),
        );
        std::thread::spawn(move || out_thread(&cfg, &run, &session, &is_local, &local_gen, &stop, &last_heard))
    };
    let res = in_thread(cfg, &run, &session, &sub, proxy, &is_local, &local_gen, &stop, &rtt, &last_heard);
    stop.store(true, Ordering::Relaxed);
    let sent = out.join().map_err(|_| "bridge: the out thread panicked".to_string())??;
    let (received, exit) = res?;
    let _ = session.close().wait();
    let mut v = rtt.lock().expect("rtt lock").clone();
    Ok(BridgeReport { rtt_us: Percentiles::of(&mut v), sent, received, exit })
}

/// iceoryx2 -> zenoh.
fn out_thread(
    cfg: &BridgeConfig,
    run: &Run,
    session: &zenoh::Session,
    is_local: &[bool],
    local_gen: &Mutex<Vec<u32>>,
    stop: &AtomicBool,
    last_heard: &Mutex<Instant>,
) -> Result<u64, String> {
    let (n, kw) = (cfg.shape.agents, cfg.shape.worlds);
    let k = keys(&cfg.run);
    let node = run.node::<S>(&format!("{}/bridge/out", run.names.prefix()))?;
    let put = |key: String, bytes: Vec<u8>| put_sample(session, key, bytes);
    let mut sent = 0u64;
    // Wake-ups: what the remote agents would be woken for (packets, neighbours'
    // messages, weights), and on an agent host the world's (local actions).
    let mut listeners: Vec<Listener<S>> = Vec::new();
    let mut keep_events = Vec::new();
    for j in (0..n).filter(|&j| !is_local[j]) {
        let f = open_event(&node, &run.names.agent_wake(j))?;
        listeners.push(listener(&f)?);
        keep_events.push(f);
    }
    let actions_f = ps!(node, run.names.actions(), [ActionRow], ActionHeader)
        .open()
        .map_err(|x| format!("bridge: opening actions: {x:?}"))?;
    let weights_f = ps!(node, run.names.weights(), [f32], WeightsHeader)
        .open()
        .map_err(|x| format!("bridge: opening weights: {x:?}"))?;
    let mut senses_subs: Vec<Option<RowSubscriber<S, SenseItem, SensesHeader>>> = (0..n).map(|_| None).collect();
    let mut keep_senses = Vec::new();
    let mut act_sub = None;
    let mut w_sub: Option<Subscriber<S, [f32], WeightsHeader>> = None;
    if cfg.world_host {
        for j in (0..n).filter(|&j| !is_local[j]) {
            let f = ps!(node, run.names.agent_senses(j), [SenseItem], SensesHeader)
                .open()
                .map_err(|x| format!("bridge: opening senses {j}: {x:?}"))?;
            senses_subs[j] =
                Some(f.subscriber_builder().buffer_size(SENSES_BUFFER).create().map_err(|x| e("senses")(&x))?);
            keep_senses.push(f);
        }
        w_sub = Some(weights_f.subscriber_builder().create().map_err(|x| e("weights subscriber")(&x))?);
    } else {
        let wf = open_event(&node, &run.names.world_wake())?;
        listeners.push(listener(&wf)?);
        keep_events.push(wf);
        act_sub = Some(
            actions_f
                .subscriber_builder()
                .buffer_size(ACTION_BUFFER)
                .create()
                .map_err(|x| e("actions subscriber")(&x))?,
        );
    }
    let waitset = WaitSetBuilder::new().create::<S>().map_err(|x| e("waitset")(&x))?;
    let _guards = listeners
        .iter()
        .map(|l| waitset.attach_notification(l).map_err(|x| e("waitset attach")(&x)))
        .collect::<Result<Vec<_>, _>>()?;
    // Local agents' boards: read when a remote agent senses them.
    let mut boards: Vec<
        Option<(u32, Vec<EntryHandle<S, u32, BoardSlot>>, iceoryx2::port::reader::Reader<S, u32>, Board<S>)>,
    > = (0..n).map(|_| None).collect();
    let mut forwarded = vec![(0u64, 0u32, u32::MAX); n * kw * 2];
    // Which local agents a remote agent senses (world host: from the packets it forwards;
    // agent host: every local agent, since the packets of remote agents are not seen here).
    let mut wanted = vec![!cfg.world_host; n];
    let mut ping_seq = 0u64;
    // Asked every pass of the loop: by process, not by listing every node (runtime::LivenessWatch).
    let mut world_watch = crate::runtime::LivenessWatch::default();
    let mut weights_version = 0u64;
    let mut last_weights = Latest::default();
    let mut last_senses: Vec<Latest> = (0..n).map(|_| Latest::default()).collect();
    let tick = Duration::from_millis(50);
    while !stop.load(Ordering::Relaxed) && !termination_requested() {
        let _ = waitset.wait_and_process_once_with_timeout(|_| iceoryx2::prelude::CallbackProgression::Stop, tick);
        for l in &listeners {
            let _ = l.try_wait(|_| {});
        }
        // World host: packets for remote agents, then a ping per step.
        let mut stepped = false;
        for j in 0..n {
            let Some(sub) = &senses_subs[j] else { continue };
            while let Some(s) = sub.receive().map_err(|x| e("senses")(&x))? {
                let h = *s.user_header();
                for it in s.payload() {
                    if it.kind == SENSE_AGENT && is_local[it.index as usize] {
                        wanted[it.index as usize] = true;
                    }
                }
                let bytes = ser(&h, s.payload());
                put(k(&format!("senses/{j}")), bytes.clone())?;
                last_senses[j].sent(bytes);
                sent += 1;
                stepped = true;
            }
        }
        // The latest packet again while no newer one comes (the world is waiting): a zenoh
        // put reaches only the subscribers of that moment, and an agent host's bridge that
        // subscribed a moment late would otherwise leave its agent without this step's
        // packet until the world's deadline (an agent ignores a step it has served).
        for (j, last) in last_senses.iter_mut().enumerate() {
            if let Some(bytes) = last.due(SENSES_RESEND) {
                put(k(&format!("senses/{j}")), bytes)?;
                sent += 1;
            }
        }
        if stepped {
            ping_seq += 1;
            put(
                k("ping"),
                bytemuck::bytes_of(&Ping { seq: ping_seq, sent_ns: crate::runtime::monotonic_ns() }).to_vec(),
            )?;
        }
        // Agent host: local agents' actions, with generation 0 (the proxy board on the world host).
        if let Some(sub) = &act_sub {
            while let Some(s) = sub.receive().map_err(|x| e("actions")(&x))? {
                let mut h = *s.user_header();
                let j = h.agent as usize;
                if j < n && is_local[j] {
                    local_gen.lock().expect("gen lock")[j] = h.board_gen;
                    h.board_gen = 0;
                    put(k("actions"), ser(&h, s.payload()))?;
                    sent += 1;
                }
            }
        }
        // Weights (world host): forward each new version, and the latest again every
        // WEIGHTS_RESEND: a zenoh put reaches only the subscribers of that moment, and a host
        // whose bridge subscribed a moment late would otherwise never see the version its
        // agents need before they can act (the receiving bridge passes on newer versions only).
        if let Some(sub) = &w_sub {
            while let Some(s) = sub.receive().map_err(|x| e("weights")(&x))? {
                let h = *s.user_header();
                if h.version > weights_version {
                    weights_version = h.version;
                    let bytes = ser(&h, s.payload());
                    put(k("weights"), bytes.clone())?;
                    last_weights.sent(bytes);
                    sent += 1;
                }
            }
            if let Some(bytes) = last_weights.due(WEIGHTS_RESEND) {
                put(k("weights"), bytes)?;
                sent += 1;
            }
        }
        // Local agents' messages that remote agents need.
        let gens = local_gen.lock().expect("gen lock").clone();
        for i in (0..n).filter(|&i| is_local[i] && wanted[i]) {
            let gen = gens[i];
            if boards[i].as_ref().is_none_or(|b| b.0 != gen) {
                boards[i] = None;
                if let Ok(b) = open_board(&node, &run.names.agent_board(i, gen)) {
                    let r = b.reader_builder().create().map_err(|x| e("board reader")(&x))?;
                    let entries = (0..2 * kw as u32)
                        .map(|key| r.entry::<BoardSlot>(&key).map_err(|x| e("board entry")(&x)))
                        .collect::<Result<Vec<_>, _>>()?;
                    boards[i] = Some((gen, entries, r, b));
                }
            }
            let Some((_, entries, _, _)) = &boards[i] else { continue };
            for w in 0..kw {
                for p in 0..2 {
                    let slot = *entries[board_key(w, p) as usize].get();
                    let f = &mut forwarded[(i * kw + w) * 2 + p];
                    if slot.episode != 0 && (slot.episode, slot.step, slot.round) != *f {
                        *f = (slot.episode, slot.step, slot.round);
                        let wire = SlotWire { agent: i as u32, world: w as u32, slot };
                        put(k(&format!("board/{i}")), bytemuck::bytes_of(&wire).to_vec())?;
                        sent += 1;
                    }
                }
            }
        }
        // The world host's bridge ends when the world server has gone.
        if cfg.world_host && ping_seq > 0 && world_watch.check::<S>(run, &run.names.world_node()) != Liveness::Alive {
            put(k("bye"), Vec::new())?;
            break;
        }
        if last_heard.lock().expect("heard lock").elapsed() > cfg.peer_timeout {
            break;
        }
    }
    stop.store(true, Ordering::Relaxed);
    drop(keep_senses);
    drop(keep_events);
    Ok(sent)
}

/// zenoh -> iceoryx2. Returns (samples received, why it ended).
#[allow(clippy::too_many_arguments)]
fn in_thread(
    cfg: &BridgeConfig,
    run: &Run,
    session: &zenoh::Session,
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    mut proxy: Option<IoxWorld<S>>,
    is_local: &[bool],
    local_gen: &Mutex<Vec<u32>>,
    stop: &AtomicBool,
    rtt: &Mutex<Vec<f64>>,
    last_heard: &Mutex<Instant>,
) -> Result<(u64, String), String> {
    let (n, kw) = (cfg.shape.agents, cfg.shape.worlds);
    let k = keys(&cfg.run);
    let node: Node<S> = run.node::<S>(&format!("{}/bridge/in", run.names.prefix()))?;
    let prefix = k("");
    // Remote agents' boards on this host (generation 0: the world's or the proxy's).
    let mut boards: Vec<Option<OwnBoard<S>>> = (0..n).map(|_| None).collect();
    for j in (0..n).filter(|&j| !is_local[j]) {
        let b = open_board(&node, &run.names.agent_board(j, 0))?;
        boards[j] = Some(take_board(b, 0, kw)?);
    }
    let mut wakes: Vec<Option<Notifier<S>>> = (0..n).map(|_| None).collect();
    let mut keep = Vec::new();
    for i in (0..n).filter(|&i| is_local[i]) {
        let f = open_event(&node, &run.names.agent_wake(i))?;
        wakes[i] = Some(notifier(&f)?);
        keep.push(f);
    }
    // Who senses whom among the local agents' neighbours (from their packets).
    let mut local_senses: Vec<Option<RowSubscriber<S, SenseItem, SensesHeader>>> = (0..n).map(|_| None).collect();
    let mut keep_s = Vec::new();
    if cfg.world_host {
        for i in (0..n).filter(|&i| is_local[i]) {
            let f = ps!(node, run.names.agent_senses(i), [SenseItem], SensesHeader)
                .open()
                .map_err(|x| format!("bridge: opening senses {i}: {x:?}"))?;
            local_senses[i] =
                Some(f.subscriber_builder().buffer_size(SENSES_BUFFER).create().map_err(|x| e("senses")(&x))?);
            keep_s.push(f);
        }
    }
    let mut sensed_by: Vec<Vec<bool>> = vec![vec![false; n]; n]; // sensed_by[j][i]: local i senses j
    let mut world_side = if cfg.world_host {
        let f = ps!(node, run.names.actions(), [ActionRow], ActionHeader)
            .open()
            .map_err(|x| format!("bridge: opening actions: {x:?}"))?;
        let p = row_publisher(&f, kw)?;
        let wf = open_event(&node, &run.names.world_wake())?;
        Some((p, notifier(&wf)?, f, wf))
    } else {
        None
    };
    let mut trainer = if cfg.world_host {
        None
    } else {
        Some(
            IoxTrainer::<S>::open_with(run.clone(), &format!("{}/bridge/weights", run.names.prefix()))
                .map_err(|e| e.to_string())?,
        )
    };
    let mut received = 0u64;
    let mut weights_passed = 0u64;
    let mut items: Vec<SenseItem> = Vec::new();
    let exit;
    loop {
        if stop.load(Ordering::Relaxed) {
            exit = "out thread ended".to_string();
            break;
        }
        if termination_requested() {
            exit = "terminated".to_string();
            break;
        }
        if last_heard.lock().expect("heard lock").elapsed() > cfg.peer_timeout {
            exit = format!("no word from the other host for {:?}", cfg.peer_timeout);
            break;
        }
        if let Some(t) = &mut trainer {
            // Hands the latest weights to local agents that subscribed after they came.
            t.wait(Duration::ZERO)?;
        }
        let Some(sample) = sub.recv_timeout(Duration::from_millis(100)).map_err(|e| format!("zenoh receive: {e}"))?
        else {
            continue;
        };
        *last_heard.lock().expect("heard lock") = Instant::now();
        received += 1;
        let key = sample.key_expr().as_str().strip_prefix(&prefix).unwrap_or("").to_string();
        let bytes = sample.payload().to_bytes();
        if key == "bye" {
            exit = "the world server has gone".to_string();
            break;
        } else if key == "ping" {
            if !cfg.world_host {
                put_sample(session, k("pong"), bytes.to_vec())?;
            }
        } else if key == "pong" {
            if let Ok(p) = bytemuck::try_pod_read_unaligned::<Ping>(&bytes) {
                let d = crate::runtime::monotonic_ns().saturating_sub(p.sent_ns) as f64 / 1e3;
                rtt.lock().expect("rtt lock").push(d);
            }
        } else if key == "actions" {
            if let (Some((p, wake, _, _)), Some((h, rows))) = (&world_side, de::<ActionHeader, ActionRow>(&bytes)) {
                let s = p.loan_slice_uninit(rows.len()).map_err(|x| e("loan")(&x))?;
                let mut s = s.write_from_slice(&rows);
                *s.user_header_mut() = h;
                s.send().map_err(|x| e("send")(&x))?;
                let _ = wake.notify();
            }
        } else if key == "weights" {
            if let (Some(t), Some((h, params))) = (&mut trainer, de::<WeightsHeader, f32>(&bytes)) {
                // The world host sends the latest version again now and then: pass on newer ones only.
                if h.version > weights_passed {
                    weights_passed = h.version;
                    t.send_weights(&h, &params)?;
                }
            }
        } else if let Some(j) = key.strip_prefix("senses/").and_then(|j| j.parse::<usize>().ok()) {
            let (Some(w), Some((h, rows))) = (&mut proxy, de::<SensesHeader, SenseItem>(&bytes)) else { continue };
            if j >= n || !is_local[j] {
                continue;
            }
            // This host's board generations: its own agents' real ones, 0 for the others (the proxies).
            let gens = local_gen.lock().expect("gen lock").clone();
            items.clear();
            items.extend(rows.iter().map(|it| {
                let mut it = *it;
                if it.kind == SENSE_AGENT {
                    let a = it.index as usize;
                    it.gen = if a < n && is_local[a] { gens[a] } else { 0 };
                    if a < n {
                        sensed_by[a][j] = true;
                    }
                }
                it
            }));
            for a in 0..n {
                if !rows.iter().any(|it| it.kind == SENSE_AGENT && it.index as usize == a) {
                    sensed_by[a][j] = false;
                }
            }
            w.send_senses(j, &h, &items)?;
        } else if let Some(j) = key.strip_prefix("board/").and_then(|j| j.parse::<usize>().ok()) {
            let Ok(wire) = bytemuck::try_pod_read_unaligned::<SlotWire>(&bytes) else { continue };
            if j >= n || is_local[j] || wire.world as usize >= kw {
                continue;
            }
            let Some((_, _, own, _, _)) = &boards[j] else { continue };
            let handle: &EntryHandleMut<S, u32, BoardSlot> =
                &own[board_key(wire.world as usize, wire.slot.round as usize) as usize];
            handle.update_with_copy(wire.slot);
            // World host: learn from the local agents' newest packets who senses j.
            for i in 0..n {
                if let Some(sub) = &local_senses[i] {
                    let mut newest = None;
                    while let Some(s) = sub.receive().map_err(|x| e("senses")(&x))? {
                        newest = Some(s);
                    }
                    if let Some(s) = newest {
                        for a in 0..n {
                            sensed_by[a][i] = false;
                        }
                        for it in s.payload().iter().filter(|it| it.kind == SENSE_AGENT) {
                            if (it.index as usize) < n {
                                sensed_by[it.index as usize][i] = true;
                            }
                        }
                    }
                }
            }
            for i in 0..n {
                if sensed_by[j][i] {
                    if let Some(wk) = &wakes[i] {
                        let _ = wk.notify();
                    }
                }
            }
        }
    }
    drop(world_side.take());
    drop(trainer.take());
    drop(keep);
    drop(keep_s);
    drop(boards);
    drop(proxy.take());
    Ok((received, exit))
}
