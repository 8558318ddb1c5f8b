//! The PyO3 bindings: module `informarl._core` (the Python package wraps it).
//!
//! Arrays out are NumPy arrays that take over the Rust `Vec` the worlds
//! wrote into (no copy); arrays in are read in place and copied once into
//! the network's own input buffers. Every failure of the core is a Python
//! `ValueError` (bad values) or `TypeError` (wrong types or dtypes) whose
//! message names the argument; the world and the network never see input
//! that could make them panic. Stepping, graph building and the network run
//! with the GIL released.

use crate::entity::{EntityGraph, EDGE_DIM, NODE_DIM};
use crate::runner::PolicyRunner;
use crate::worlds::{check_action_shape, check_actions, parse_obs_mode, shape_str, Ended, Worlds, WorldsSpec};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shm_types::graph::NOT_AGENT;
use shm_types::{GraphBatch, EDGE_FEAT_DIM, NUM_ACTIONS};
use std::path::PathBuf;
use world_server::shield::ShieldConfig;
use world_server::{EnvConfig, Task};

fn value_err(m: impl Into<String>) -> PyErr {
    PyValueError::new_err(m.into())
}

fn type_err(m: impl Into<String>) -> PyErr {
    PyTypeError::new_err(m.into())
}

/// `dtype float64, shape (3, 2)` for arrays, the type name for anything else.
fn describe(v: &Bound<'_, PyAny>) -> String {
    match v.cast::<PyUntypedArray>() {
        Ok(a) => {
            let dt = a.dtype().str().map(|s| s.to_string()).unwrap_or_default();
            format!("an array of dtype {dt} and shape {}", shape_str(a.shape()))
        }
        Err(_) => format!("a {}", v.get_type().name().map(|s| s.to_string()).unwrap_or_default()),
    }
}

/// `v` as a NumPy array: itself, or `numpy.asarray(v)` for lists, tuples and scalars.
fn as_ndarray<'py>(py: Python<'py>, v: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    if v.cast::<PyUntypedArray>().is_ok() {
        return Ok(v.clone());
    }
    py.import("numpy")?.call_method1("asarray", (v,))
}

/// A non-negative integer argument as `usize`.
fn count(name: &str, v: i64) -> PyResult<usize> {
    usize::try_from(v).map_err(|_| value_err(format!("{name}: must be >= 0, got {v}")))
}

/// A seed or episode number as `u64`.
fn u64_arg(name: &str, v: i128) -> PyResult<u64> {
    u64::try_from(v).map_err(|_| value_err(format!("{name}: must be in 0..2**64, got {v}")))
}

/// `obstacles`: an int `M`, a pair `(lo, hi)` or a string `"lo..hi"` (inclusive).
fn parse_obstacles(v: Option<&Bound<'_, PyAny>>) -> PyResult<(usize, usize)> {
    let Some(v) = v else { return Ok((3, 3)) };
    if let Ok(m) = v.extract::<i64>() {
        let m = count("obstacles", m)?;
        return Ok((m, m));
    }
    if let Ok((lo, hi)) = v.extract::<(i64, i64)>() {
        return Ok((count("obstacles", lo)?, count("obstacles", hi)?));
    }
    if let Ok(pair) = v.extract::<Vec<i64>>() {
        if let [lo, hi] = pair[..] {
            return Ok((count("obstacles", lo)?, count("obstacles", hi)?));
        }
    }
    if let Ok(s) = v.extract::<String>() {
        let parts: Vec<_> = s.split("..").map(|p| p.trim().parse::<usize>()).collect();
        match parts.as_slice() {
            [Ok(m)] => return Ok((*m, *m)),
            [Ok(lo), Ok(hi)] => return Ok((*lo, *hi)),
            _ => {}
        }
    }
    Err(type_err(format!("obstacles: expected an int M, a pair (lo, hi) or 'lo..hi', got {}", describe(v))))
}

/// Reads integer actions of shape `(K, N)` or `(K * N,)` into `out`, checking every value.
fn read_actions(py: Python<'_>, v: &Bound<'_, PyAny>, k: usize, n: usize, out: &mut [u8]) -> PyResult<()> {
    let arr =
        as_ndarray(py, v).map_err(|_| type_err(format!("actions: expected an integer array, got {}", describe(v))))?;
    macro_rules! try_dtype {
        ($($t:ty),*) => {$(
            if let Ok(a) = arr.cast::<PyArrayDyn<$t>>() {
                let ro = a.try_readonly().map_err(|e| value_err(format!("actions: {e}")))?;
                let view = ro.as_array();
                check_action_shape(view.shape(), k, n).map_err(value_err)?;
                return match view.as_slice() {
                    Some(s) => check_actions(s.iter().copied(), n, out),
                    None => check_actions(view.iter().copied(), n, out),
                }
                .map_err(value_err);
            }
        )*};
    }
    try_dtype!(u8, i64, i32, i16, i8, u16, u32, u64);
    Err(type_err(format!("actions: expected integers (e.g. dtype uint8 or int64), got {}", describe(v))))
}

/// Copies a float32 array of `ndim` dimensions into `out`; returns its shape.
fn read_f32(v: &Bound<'_, PyAny>, what: &str, ndim: usize, out: &mut Vec<f32>) -> PyResult<Vec<usize>> {
    let bad = || type_err(format!("{what}: expected a float32 array with {ndim} dimensions, got {}", describe(v)));
    let a = v.cast::<PyArrayDyn<f32>>().map_err(|_| bad())?;
    let ro = a.try_readonly().map_err(|e| value_err(format!("{what}: {e}")))?;
    let view = ro.as_array();
    if view.ndim() != ndim {
        return Err(bad());
    }
    out.clear();
    match view.as_slice() {
        Some(s) => out.extend_from_slice(s),
        None => out.extend(view.iter().copied()),
    }
    Ok(view.shape().to_vec())
}

/// Copies a 1-D array of element type `T` into `out`.
fn read_vec<T: numpy::Element + Copy>(v: &Bound<'_, PyAny>, what: &str, dtype: &str, out: &mut Vec<T>) -> PyResult<()> {
    let bad = || type_err(format!("{what}: expected a 1-D {dtype} array, got {}", describe(v)));
    let a = v.cast::<PyArray1<T>>().map_err(|_| bad())?;
    let ro = a.try_readonly().map_err(|e| value_err(format!("{what}: {e}")))?;
    out.clear();
    out.extend(ro.as_array().iter().copied());
    Ok(())
}

/// A `Graph` (or any object with its attributes) back into a [`GraphBatch`].
fn read_graph(v: &Bound<'_, PyAny>, out: &mut GraphBatch, scratch: &mut Vec<f32>) -> PyResult<()> {
    let attr = |name: &str| {
        v.getattr(name).map_err(|_| {
            type_err(format!(
                "graph: expected a Graph (offsets, src_agent, src_type, feat, dist, worlds, agents), got {} without `{name}`",
                describe(v)
            ))
        })
    };
    let worlds: i64 = attr("worlds")?.extract().map_err(|_| type_err("graph.worlds: expected an int"))?;
    let agents: i64 = attr("agents")?.extract().map_err(|_| type_err("graph.agents: expected an int"))?;
    out.worlds = count("graph.worlds", worlds)?;
    out.agents = count("graph.agents", agents)?;
    read_vec(&attr("offsets")?, "graph.offsets", "uint32", &mut out.offsets)?;
    read_vec(&attr("src_agent")?, "graph.src_agent", "uint32", &mut out.src_agent)?;
    read_vec(&attr("src_type")?, "graph.src_type", "uint8", &mut out.src_type)?;
    read_vec(&attr("dist")?, "graph.dist", "float32", &mut out.dist)?;
    let shape = read_f32(&attr("feat")?, "graph.feat", 2, scratch)?;
    if shape[1] != EDGE_FEAT_DIM {
        return Err(value_err(format!("graph.feat: expected shape (E, {EDGE_FEAT_DIM}), got {}", shape_str(&shape))));
    }
    out.feat.clear();
    out.feat.extend(scratch.chunks_exact(EDGE_FEAT_DIM).map(|c| [c[0], c[1], c[2], c[3], c[4], c[5]]));
    out.validate().map_err(|e| value_err(format!("graph: {e}")))
}

/// Reads a 1-D bool array of `k` flags.
fn read_flags(v: &Bound<'_, PyAny>, what: &str, k: usize, out: &mut Vec<bool>) -> PyResult<()> {
    let bad =
        || type_err(format!("{what}: expected a 1-D bool array of {k} flags (one per world), got {}", describe(v)));
    let a = v.cast::<PyArrayDyn<bool>>().map_err(|_| bad())?;
    let ro = a.try_readonly().map_err(|e| value_err(format!("{what}: {e}")))?;
    let view = ro.as_array();
    if view.shape() != [k] {
        return Err(value_err(format!("{what}: expected shape ({k},), got {}", shape_str(view.shape()))));
    }
    out.clear();
    out.extend(view.iter().copied());
    Ok(())
}

/// The JSON text of a config as a Python dict.
fn json_dict<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// The agent-entity graph of K worlds in CSR form over the receiving agents
/// (the network's input; `shm_types::GraphBatch`).
///
/// Receiver `r = w * agents + i` (world `w`, agent `i`) owns edges
/// `offsets[r]:offsets[r + 1]`. Per edge: `src_agent` the sending agent's
/// global index `w * agents + j` (or `NOT_AGENT` = 2**32 - 1 for a goal or an
/// obstacle), `src_type` 0 agent / 1 goal / 2 obstacle, `feat` `[v_j - v_i,
/// p_j - p_i, g_j - p_i]` (6), `dist` `|p_j - p_i|`.
#[pyclass(module = "informarl._core", name = "Graph", frozen)]
pub struct PyGraph {
    /// Number of worlds K.
    #[pyo3(get)]
    worlds: usize,
    /// Agents per world N.
    #[pyo3(get)]
    agents: usize,
    /// `[K * N + 1]` uint32 CSR offsets over receivers.
    #[pyo3(get)]
    offsets: Py<PyArray1<u32>>,
    /// `[E]` uint32 sender agent (global index) or `NOT_AGENT`.
    #[pyo3(get)]
    src_agent: Py<PyArray1<u32>>,
    /// `[E]` uint8 sender entity type (0 agent, 1 goal, 2 obstacle).
    #[pyo3(get)]
    src_type: Py<PyArray1<u8>>,
    /// `[E, 6]` float32 receiver-relative features.
    #[pyo3(get)]
    feat: Py<PyArray2<f32>>,
    /// `[E]` float32 distances.
    #[pyo3(get)]
    dist: Py<PyArray1<f32>>,
}

impl PyGraph {
    /// Hands the batch's vectors to NumPy (no copy).
    fn from_batch(py: Python<'_>, g: GraphBatch) -> Self {
        let feat = Array2::from(g.feat);
        PyGraph {
            worlds: g.worlds,
            agents: g.agents,
            offsets: PyArray1::from_vec(py, g.offsets).unbind(),
            src_agent: PyArray1::from_vec(py, g.src_agent).unbind(),
            src_type: PyArray1::from_vec(py, g.src_type).unbind(),
            feat: PyArray2::from_owned_array(py, feat).unbind(),
            dist: PyArray1::from_vec(py, g.dist).unbind(),
        }
    }
}

#[pymethods]
impl PyGraph {
    /// `src_agent` of an edge whose sender is a goal or an obstacle.
    #[classattr]
    const NOT_AGENT: u32 = NOT_AGENT;

    /// Number of edges E.
    #[getter]
    fn edges(&self, py: Python<'_>) -> usize {
        self.dist.bind(py).len()
    }

    fn __repr__(&self, py: Python<'_>) -> String {
        format!("Graph(worlds={}, agents={}, edges={})", self.worlds, self.agents, self.edges(py))
    }
}

/// K worlds stepped together in Rust: `VecEnv(task, agents, worlds=K, ...)`.
///
/// Arguments: `task` ("target", "coverage", "formation", "line"), `agents`
/// N, `worlds` K, `obstacles` (an int M, a pair (lo, hi) or "lo..hi": drawn
/// per episode), `seed` (the run seed; world w's episode e depends only on
/// (seed, w, e)), `obs_mode` ("local" [v, p, g - p] (6), "global", "global-no-goals", "nbd"),
/// `graph` (also build the agent-entity graph every step, the InforMARL
/// network's input), `autoreset` (a world whose episode reached `episode_len`
/// steps starts its next episode within the same step), `episode_len`,
/// `sensing_radius`, `spawn_scale`, `nbd_dist`, `max_nbd_entities`,
/// `first_world` (global index of world 0).
///
/// `reset(seed=None, episode=None)` -> `(obs, info)`;
/// `step(actions)` -> `(obs, rewards, terminated, truncated, info)` with
/// `obs` float32 `[K, N, obs_dim]`, `rewards` float32 `[K, N]` (each agent's
/// shared team reward), `terminated` / `truncated` bool `[K]` (no task
/// terminates; truncated = the time limit), `info["graph"]` a `Graph` (when
/// `graph=True`), and when episodes ended `info["episode"]`, a dict of
/// arrays over the ended worlds: `world`, `episode`, `reward`, `T`, `col`,
/// `success`. Actions: integers in 0..=4 of shape `(K, N)` or `(K * N,)`.
#[pyclass(module = "informarl._core", name = "VecEnv")]
pub struct PyVecEnv {
    w: Worlds,
    graph: bool,
    acts: Vec<u8>,
    edges_hint: usize,
}

impl PyVecEnv {
    /// A graph batch with room for the last step's edges.
    fn graph_buffer(&self) -> GraphBatch {
        let (kn, e) = (self.w.worlds() * self.w.agents(), self.edges_hint + self.edges_hint / 8 + 16);
        GraphBatch {
            offsets: Vec::with_capacity(kn + 1),
            src_agent: Vec::with_capacity(e),
            src_type: Vec::with_capacity(e),
            feat: Vec::with_capacity(e),
            dist: Vec::with_capacity(e),
            ..Default::default()
        }
    }

    /// Observation (and graph) of the current state, computed without the GIL.
    fn observe<'py>(&mut self, py: Python<'py>) -> PyResult<(Bound<'py, PyArray3<f32>>, Bound<'py, PyDict>)> {
        let (k, n, d) = (self.w.worlds(), self.w.agents(), self.w.obs_dim());
        let mut obs = vec![0.0f32; k * n * d];
        let mut g = self.graph.then(|| self.graph_buffer());
        let w = &mut self.w;
        py.detach(|| {
            w.observe(&mut obs);
            if let Some(g) = g.as_mut() {
                w.build_graph(g);
            }
        });
        self.finish(py, obs, g)
    }

    fn finish<'py>(
        &mut self,
        py: Python<'py>,
        obs: Vec<f32>,
        g: Option<GraphBatch>,
    ) -> PyResult<(Bound<'py, PyArray3<f32>>, Bound<'py, PyDict>)> {
        let (k, n, d) = (self.w.worlds(), self.w.agents(), self.w.obs_dim());
        let obs = Array3::from_shape_vec((k, n, d), obs).map_err(|e| value_err(e.to_string()))?;
        let info = PyDict::new(py);
        if let Some(g) = g {
            self.edges_hint = g.edges();
            info.set_item("graph", PyGraph::from_batch(py, g))?;
        }
        Ok((PyArray3::from_owned_array(py, obs), info))
    }
}

/// Ended episodes as a dict of arrays.
fn episodes_dict<'py>(py: Python<'py>, ended: &[Ended]) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("world", PyArray1::from_iter(py, ended.iter().map(|e| e.world as i64)))?;
    d.set_item("episode", PyArray1::from_iter(py, ended.iter().map(|e| e.episode)))?;
    d.set_item("reward", PyArray1::from_iter(py, ended.iter().map(|e| e.metrics.reward)))?;
    d.set_item("T", PyArray1::from_iter(py, ended.iter().map(|e| e.metrics.t)))?;
    d.set_item("col", PyArray1::from_iter(py, ended.iter().map(|e| e.metrics.col)))?;
    d.set_item("success", PyArray1::from_iter(py, ended.iter().map(|e| e.metrics.success)))?;
    Ok(d)
}

type StepOut<'py> = (
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyDict>,
);

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (task = "target", agents = 3, worlds = 1, obstacles = None, seed = 0, obs_mode = "local",
        graph = true, autoreset = true, episode_len = 25, sensing_radius = 1.0, spawn_scale = 1.0,
        nbd_dist = 1.0, max_nbd_entities = 3, first_world = 0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        task: &str,
        agents: i64,
        worlds: i64,
        obstacles: Option<&Bound<'_, PyAny>>,
        seed: i128,
        obs_mode: &str,
        graph: bool,
        autoreset: bool,
        episode_len: i64,
        sensing_radius: f32,
        spawn_scale: f32,
        nbd_dist: f32,
        max_nbd_entities: i64,
        first_world: i64,
    ) -> PyResult<Self> {
        let task: Task = task.parse().map_err(|e: world_server::ConfigError| value_err(e.to_string()))?;
        let (lo, hi) = parse_obstacles(obstacles)?;
        let cfg = EnvConfig {
            task,
            agents: count("agents", agents)?,
            obstacles_min: lo,
            obstacles_max: hi,
            sensing_radius,
            episode_len: count("episode_len", episode_len)?,
            nbd_dist,
            max_nbd_entities: count("max_nbd_entities", max_nbd_entities)?,
            spawn_scale,
            // The paper's reward, no training shaping.
            ..EnvConfig::default()
        };
        let spec = WorldsSpec {
            cfg,
            worlds: count("worlds", worlds)?,
            first_world: count("first_world", first_world)?,
            seed: u64_arg("seed", seed)?,
            obs_mode: parse_obs_mode(obs_mode).map_err(value_err)?,
            autoreset,
        };
        let w = Worlds::new(spec).map_err(value_err)?;
        let kn = w.worlds() * w.agents();
        Ok(PyVecEnv { w, graph, acts: vec![0; kn], edges_hint: 0 })
    }

    /// Starts new episodes; returns `(obs, info)`. `seed`: restart the run
    /// with this seed at episode 0; otherwise the first reset starts episode
    /// 0 and later ones each world's next episode. `episode`: start exactly
    /// this episode number in every world.
    #[pyo3(signature = (seed = None, episode = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<i128>,
        episode: Option<i128>,
    ) -> PyResult<(Bound<'py, PyArray3<f32>>, Bound<'py, PyDict>)> {
        let seed = seed.map(|s| u64_arg("seed", s)).transpose()?;
        let episode = episode.map(|e| u64_arg("episode", e)).transpose()?;
        self.w.reset(seed, episode).map_err(value_err)?;
        self.observe(py)
    }

    /// Advances every world one step with `actions` (integers in 0..=4, shape
    /// `(K, N)` or `(K * N,)`); returns `(obs, rewards, terminated, truncated, info)`.
    fn step<'py>(&mut self, py: Python<'py>, actions: &Bound<'py, PyAny>) -> PyResult<StepOut<'py>> {
        let (k, n, d) = (self.w.worlds(), self.w.agents(), self.w.obs_dim());
        read_actions(py, actions, k, n, &mut self.acts)?;
        let mut obs = vec![0.0f32; k * n * d];
        let mut rewards = vec![0.0f32; k * n];
        let mut trunc = vec![false; k];
        let mut ended = Vec::new();
        let mut g = self.graph.then(|| self.graph_buffer());
        let (w, acts) = (&mut self.w, &self.acts);
        py.detach(|| -> Result<(), String> {
            w.step(acts, &mut rewards, &mut trunc, &mut ended)?;
            w.observe(&mut obs);
            if let Some(g) = g.as_mut() {
                w.build_graph(g);
            }
            Ok(())
        })
        .map_err(value_err)?;
        let (obs, info) = self.finish(py, obs, g)?;
        if !ended.is_empty() {
            info.set_item("episode", episodes_dict(py, &ended)?)?;
        }
        let rewards = Array2::from_shape_vec((k, n), rewards).map_err(|e| value_err(e.to_string()))?;
        Ok((
            obs,
            PyArray2::from_owned_array(py, rewards),
            PyArray1::from_vec(py, vec![false; k]),
            PyArray1::from_vec(py, trunc),
            info,
        ))
    }

    /// The contact shield's actions uint8 `[K, N]` in the current state (Target
    /// only): from `logits` float32 `[K, N, 5]` (`Policy.logits` after `act`),
    /// each agent's most likely action unless it is predicted to bring the agent
    /// into contact, as `trainer eval --shield` and `agent-proc --shield` act.
    /// The env remembers each agent's episode (the shield's patience). `settings`:
    /// the shield's settings as `trainer eval --shield-settings` reads them
    /// (`"goal_zone=0.2,patience=6"`; default: the defaults).
    #[pyo3(signature = (logits, settings = None))]
    fn shield<'py>(
        &mut self,
        py: Python<'py>,
        logits: &Bound<'py, PyAny>,
        settings: Option<&str>,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        let cfg = parse_shield_settings("settings", settings)?;
        let (k, n) = (self.w.worlds(), self.w.agents());
        let mut z = Vec::new();
        let shape = read_f32(logits, "logits", 3, &mut z)?;
        if shape != [k, n, NUM_ACTIONS] {
            return Err(value_err(format!(
                "logits: expected shape ({k}, {n}, {NUM_ACTIONS}), got {}",
                shape_str(&shape)
            )));
        }
        let mut out = vec![0u8; k * n];
        self.w.shield(&cfg, &z, &mut out).map_err(value_err)?;
        let out = Array2::from_shape_vec((k, n), out).map_err(|e| value_err(e.to_string()))?;
        Ok(PyArray2::from_owned_array(py, out))
    }

    /// The observations of the current state in `mode` (default: the env's
    /// `obs_mode`), float32 `[K, N, obs_dim(mode)]`.
    #[pyo3(signature = (mode = None))]
    fn observe_mode<'py>(&self, py: Python<'py>, mode: Option<&str>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let m = match mode {
            Some(s) => parse_obs_mode(s).map_err(value_err)?,
            None => self.w.spec().obs_mode,
        };
        let (k, n, d) = (self.w.worlds(), self.w.agents(), self.w.obs_dim_of(m));
        let mut obs = vec![0.0f32; k * n * d];
        self.w.observe_mode(m, &mut obs);
        let obs = Array3::from_shape_vec((k, n, d), obs).map_err(|e| value_err(e.to_string()))?;
        Ok(PyArray3::from_owned_array(py, obs))
    }

    /// The agent-entity graph of the current state as a `Graph` (CSR over agents).
    fn graph<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyGraph>> {
        let mut g = self.graph_buffer();
        let w = &mut self.w;
        py.detach(|| w.build_graph(&mut g));
        Bound::new(py, PyGraph::from_batch(py, g))
    }

    /// The graph of the current state with one node per entity, in PyTorch
    /// Geometric's layout: a dict of `x` float32 `[P, 9]` (`[v, p, g,
    /// one-hot agent/goal/obstacle]`), `edge_index` int64 `[2, E]` (sender
    /// node, receiving agent's node), `edge_attr` float32 `[E, 7]` (`[v_j -
    /// v_i, p_j - p_i, g_j - p_i, |p_j - p_i|]`), `batch` int64 `[P]` (world
    /// of each node), `ptr` int64 `[K + 1]` (first node of each world; its N
    /// agents, then its N goals, then its obstacles).
    fn entity_graph<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut eg = EntityGraph::default();
        let w = &mut self.w;
        py.detach(|| w.entity_graph(&mut eg)).map_err(value_err)?;
        let e = eg.edges();
        let d = PyDict::new(py);
        let x: Array2<f32> = Array2::from(eg.x);
        let ei = Array2::from_shape_vec((2, e), eg.edge_index).map_err(|e| value_err(e.to_string()))?;
        let ea: Array2<f32> = Array2::from(eg.edge_attr);
        d.set_item("x", PyArray2::from_owned_array(py, x))?;
        d.set_item("edge_index", PyArray2::from_owned_array(py, ei))?;
        d.set_item("edge_attr", PyArray2::from_owned_array(py, ea))?;
        d.set_item("batch", PyArray1::from_owned_array(py, Array1::from(eg.batch)))?;
        d.set_item("ptr", PyArray1::from_vec(py, eg.ptr))?;
        Ok(d)
    }

    /// The paper's metrics of every world's current episode so far: a dict
    /// of arrays `[K]` `reward`, `T`, `col`, `success`, `steps`, `episode`.
    fn metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let k = self.w.worlds();
        let m: Vec<_> = (0..k).map(|w| self.w.metrics(w)).collect();
        let d = PyDict::new(py);
        d.set_item("reward", PyArray1::from_iter(py, m.iter().map(|e| e.reward)))?;
        d.set_item("T", PyArray1::from_iter(py, m.iter().map(|e| e.t)))?;
        d.set_item("col", PyArray1::from_iter(py, m.iter().map(|e| e.col)))?;
        d.set_item("success", PyArray1::from_iter(py, m.iter().map(|e| e.success)))?;
        d.set_item("steps", PyArray1::from_iter(py, (0..k).map(|w| self.w.env().steps_done(w) as i64)))?;
        d.set_item("episode", PyArray1::from_iter(py, (0..k).map(|w| self.w.env().episode(w))))?;
        Ok(d)
    }

    /// Number of worlds K.
    #[getter]
    fn worlds(&self) -> usize {
        self.w.worlds()
    }
    /// Agents per world N.
    #[getter]
    fn agents(&self) -> usize {
        self.w.agents()
    }
    /// Width of one agent's observation in `obs_mode`.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.w.obs_dim()
    }
    /// The observation mode (`local`, `global`, `global-no-goals`, `nbd`).
    #[getter]
    fn obs_mode(&self) -> &'static str {
        self.w.spec().obs_mode.name()
    }
    /// Whether `step` and `reset` build the graph.
    #[getter]
    fn builds_graph(&self) -> bool {
        self.graph
    }
    /// The task's name.
    #[getter]
    fn task(&self) -> &'static str {
        self.w.spec().cfg.task.name()
    }
    /// Steps per episode (the time limit).
    #[getter]
    fn episode_len(&self) -> usize {
        self.w.spec().cfg.episode_len
    }
    /// The run seed (of the last seeded reset).
    #[getter]
    fn seed(&self) -> u64 {
        self.w.spec().seed
    }
    /// Global index of world 0.
    #[getter]
    fn first_world(&self) -> usize {
        self.w.spec().first_world
    }
    /// Whether truncated worlds start their next episode within the step.
    #[getter]
    fn autoreset(&self) -> bool {
        self.w.spec().autoreset
    }
    /// The worlds' configuration as a dict (the fields of world_server::EnvConfig).
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.w.spec().cfg).map_err(|e| value_err(e.to_string()))?;
        json_dict(py, &text)
    }

    fn __repr__(&self) -> String {
        let c = &self.w.spec().cfg;
        format!(
            "VecEnv(task='{}', agents={}, worlds={}, obstacles=({}, {}), obs_mode='{}', graph={}, autoreset={})",
            c.task.name(),
            c.agents,
            self.w.worlds(),
            c.obstacles_min,
            c.obstacles_max,
            self.obs_mode(),
            if self.graph { "True" } else { "False" },
            if self.w.spec().autoreset { "True" } else { "False" },
        )
    }
}

/// A trained policy (`load_policy(path)`): the checkpoint's actor acting
/// greedily, with the GRU state kept per agent.
///
/// `act(obs, graph=None, starts=None)` -> uint8 actions `[K, N]` from a
/// `VecEnv` step's `obs` float32 `[K, N, obs_dim]` and `info["graph"]`;
/// `starts` bool `[K]` marks worlds whose episode starts at this step (their
/// state is zeroed first; pass the previous step's `truncated`). The first
/// call after loading or `reset()` starts every world. The greedy rule is
/// the trainer's: argmax of the logits, first maximum.
#[pyclass(module = "informarl._core", name = "Policy")]
pub struct PyPolicy {
    r: PolicyRunner,
    path: String,
    obs: Vec<f32>,
    graph: GraphBatch,
    feat: Vec<f32>,
    starts: Vec<bool>,
    h0: Vec<f32>,
    logits: Vec<f32>,
    logits_shape: (usize, usize),
}

impl PyPolicy {
    /// Reads `obs` (`[K, N, D]`), the optional graph and flags into the buffers; returns (K, N).
    fn read_inputs(
        &mut self,
        obs: &Bound<'_, PyAny>,
        graph: Option<&Bound<'_, PyAny>>,
        starts: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<(usize, usize, bool)> {
        let shape = read_f32(obs, "obs", 3, &mut self.obs)?;
        let (k, n, d) = (shape[0], shape[1], shape[2]);
        if d != self.r.obs_dim() {
            return Err(value_err(format!(
                "obs: this policy reads {} observations of width {}, got width {d} (shape {})",
                self.obs_mode_name(),
                self.r.obs_dim(),
                shape_str(&shape)
            )));
        }
        let has_graph = match graph {
            Some(g) if !g.is_none() => {
                read_graph(g, &mut self.graph, &mut self.feat)?;
                true
            }
            _ => false,
        };
        match starts {
            Some(s) if !s.is_none() => read_flags(s, "starts", k, &mut self.starts)?,
            _ => {
                self.starts.clear();
                self.starts.resize(k, false);
            }
        }
        Ok((k, n, has_graph))
    }

    fn obs_mode_name(&self) -> &'static str {
        match self.r.obs_mode() {
            None => "graph",
            Some(m) => m.name(),
        }
    }
}

/// `(logits [K, N, 5], h [K, N, H])` of `Policy.forward`.
type ForwardOut<'py> = (Bound<'py, PyArray3<f32>>, Bound<'py, PyArray3<f32>>);

#[pymethods]
impl PyPolicy {
    /// Greedy actions uint8 `[K, N]` for one step of K worlds (class docs).
    #[pyo3(signature = (obs, graph = None, starts = None))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        graph: Option<&Bound<'py, PyAny>>,
        starts: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray2<u8>>> {
        let (k, n, has_graph) = self.read_inputs(obs, graph, starts)?;
        let mut actions = vec![0u8; k * n];
        let PyPolicy { r, obs, graph, starts, logits, .. } = self;
        let g = has_graph.then_some(&*graph);
        py.detach(|| -> Result<(), String> {
            let l = r.act(k, n, obs, g, Some(starts), &mut actions)?;
            logits.clear();
            logits.extend_from_slice(l);
            Ok(())
        })
        .map_err(value_err)?;
        self.logits_shape = (k, n);
        let actions = Array2::from_shape_vec((k, n), actions).map_err(|e| value_err(e.to_string()))?;
        Ok(PyArray2::from_owned_array(py, actions))
    }

    /// One step without touching the policy's state: `(logits float32 [K, N,
    /// 5], h float32 [K, N, H])` from the recurrent state `h` `[K, N, H]`
    /// (zeros when None), zeroed first in the worlds flagged in `starts`.
    #[pyo3(signature = (obs, graph = None, h = None, starts = None))]
    fn forward<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        graph: Option<&Bound<'py, PyAny>>,
        h: Option<&Bound<'py, PyAny>>,
        starts: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<ForwardOut<'py>> {
        let (k, n, has_graph) = self.read_inputs(obs, graph, starts)?;
        let hd = self.r.state_dim();
        match h {
            Some(h) if !h.is_none() => {
                let shape = read_f32(h, "h", 3, &mut self.h0)?;
                if shape != [k, n, hd] {
                    return Err(value_err(format!("h: expected shape ({k}, {n}, {hd}), got {}", shape_str(&shape))));
                }
            }
            _ => {
                self.h0.clear();
                self.h0.resize(k * n * hd, 0.0);
            }
        }
        let PyPolicy { r, obs, graph, starts, h0, .. } = self;
        let g = has_graph.then_some(&*graph);
        let (l, hn) = py
            .detach(|| r.forward(k, n, obs, g, starts, h0).map(|(l, h)| (l.to_vec(), h.to_vec())))
            .map_err(value_err)?;
        let l = Array3::from_shape_vec((k, n, NUM_ACTIONS), l).map_err(|e| value_err(e.to_string()))?;
        let hn = Array3::from_shape_vec((k, n, hd), hn).map_err(|e| value_err(e.to_string()))?;
        Ok((PyArray3::from_owned_array(py, l), PyArray3::from_owned_array(py, hn)))
    }

    /// Forgets the recurrent state: the next `act` starts every world.
    fn reset(&mut self) {
        self.r.reset();
    }

    /// Logits float32 `[K, N, 5]` of the last `act` (None before the first).
    #[getter]
    fn logits<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray3<f32>>>> {
        if self.logits.is_empty() {
            return Ok(None);
        }
        let (k, n) = self.logits_shape;
        let l =
            Array3::from_shape_vec((k, n, NUM_ACTIONS), self.logits.clone()).map_err(|e| value_err(e.to_string()))?;
        Ok(Some(PyArray3::from_owned_array(py, l)))
    }

    /// Recurrent state float32 `[K, N, H]` after the last `act` (None before the first).
    #[getter]
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyArray3<f32>>>> {
        let s = self.r.state();
        if s.is_empty() {
            return Ok(None);
        }
        let (k, n) = self.logits_shape;
        let h = Array3::from_shape_vec((k, n, self.r.state_dim()), s.to_vec()).map_err(|e| value_err(e.to_string()))?;
        Ok(Some(PyArray3::from_owned_array(py, h)))
    }

    /// What the actor reads: "graph" (local observation + agent-entity
    /// graph, InforMARL) or the flat mode of an RMAPPO baseline ("local",
    /// "global", "nbd"). Create the `VecEnv` with the matching `obs_mode`
    /// (and `graph=True` for "graph").
    #[getter]
    fn obs_mode(&self) -> &'static str {
        self.obs_mode_name()
    }
    /// Width of one agent's observation the actor reads.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.r.obs_dim()
    }
    /// Width H of each agent's recurrent state (0 if not recurrent).
    #[getter]
    fn state_dim(&self) -> usize {
        self.r.state_dim()
    }
    /// The checkpoint file read.
    #[getter]
    fn path(&self) -> &str {
        &self.path
    }
    /// The worlds the policy was trained in (world_server::EnvConfig fields).
    #[getter]
    fn env_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.r.spec.env).map_err(|e| value_err(e.to_string()))?;
        json_dict(py, &text)
    }
    /// The architecture (policy::ModelConfig fields).
    #[getter]
    fn model_config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.r.model.cfg).map_err(|e| value_err(e.to_string()))?;
        json_dict(py, &text)
    }

    /// The actor's weights: a dict from the checkpoint's tensor names
    /// (`actor.<name>`) to float32 arrays of their shapes (python/README.md).
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let params = &self.r.model.actor_params;
        for e in self.r.model.actor.layout().entries() {
            let a = PyArray1::from_slice(py, &params[e.range()]).reshape(e.shape.clone())?;
            d.set_item(format!("actor.{}", e.name), a)?;
        }
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let c = &self.r.spec.env;
        format!(
            "Policy('{}', obs_mode='{}', trained on {} N={} M={}..{})",
            self.path,
            self.obs_mode_name(),
            c.task.name(),
            c.agents,
            c.obstacles_min,
            c.obstacles_max
        )
    }
}

fn runner_from_path(path: &std::path::Path) -> PyResult<PolicyRunner> {
    if !path.exists() {
        return Err(PyFileNotFoundError::new_err(format!("{}: no such checkpoint file or run folder", path.display())));
    }
    PolicyRunner::load(path).map_err(value_err)
}

/// Reads a trainer checkpoint (a `.safetensors` file, or a run folder: its
/// newest usable checkpoint) and returns its `Policy`. A missing path raises
/// FileNotFoundError; a truncated, corrupt (checksum) or foreign file
/// ValueError naming the problem.
#[pyfunction]
pub fn load_policy(py: Python<'_>, path: PathBuf) -> PyResult<PyPolicy> {
    let r = py.detach(|| runner_from_path(&path))?;
    Ok(PyPolicy {
        r,
        path: path.display().to_string(),
        obs: Vec::new(),
        graph: GraphBatch::default(),
        feat: Vec::new(),
        starts: Vec::new(),
        h0: Vec::new(),
        logits: Vec::new(),
        logits_shape: (0, 0),
    })
}

/// The reference evaluation, the very code of `trainer eval`: greedy
/// episodes of `path`'s policy (one world per episode) at `seed`, optionally
/// with another agent count or obstacle range, and with `shield=True` every
/// greedy action through the contact shield (Target; `trainer eval --shield`).
/// `shield_settings` sets the shield's settings (as `VecEnv.shield`'s `settings`).
/// Returns a dict `reward`, `T`, `col`, `S` (percent), `episodes`, `shield` and
/// `shield_settings` (their text form, as `trainer eval --json` gives it; `None` without the shield).
#[pyfunction]
#[pyo3(signature = (path, episodes = 100, seed = 1, agents = None, obstacles = None, threads = 2, shield = false, shield_settings = None))]
#[allow(clippy::too_many_arguments)]
pub fn trainer_eval<'py>(
    py: Python<'py>,
    path: PathBuf,
    episodes: i64,
    seed: i128,
    agents: Option<i64>,
    obstacles: Option<&Bound<'py, PyAny>>,
    threads: i64,
    shield: bool,
    shield_settings: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    if shield_settings.is_some() && !shield {
        return Err(value_err("shield_settings: needs shield=True"));
    }
    let settings = parse_shield_settings("shield_settings", shield_settings)?;
    let episodes = count("episodes", episodes)?;
    if episodes == 0 {
        return Err(value_err("episodes: must be at least 1"));
    }
    let seed = u64_arg("seed", seed)?;
    let threads = count("threads", threads)?.max(1);
    let r = py.detach(|| runner_from_path(&path))?;
    let mut env = r.spec.env.clone();
    if let Some(n) = agents {
        env.agents = count("agents", n)?;
    }
    if let Some(o) = obstacles {
        (env.obstacles_min, env.obstacles_max) = parse_obstacles(Some(o))?;
    }
    env.validate().map_err(|e| value_err(e.to_string()))?;
    let shield = shield.then_some(settings);
    let rep = py
        .detach(|| trainer::eval::evaluate_shielded(&r.model, &env, episodes, seed, threads, shield))
        .map_err(value_err)?;
    let d = PyDict::new(py);
    d.set_item("reward", rep.reward)?;
    d.set_item("T", rep.t)?;
    d.set_item("col", rep.col)?;
    d.set_item("S", rep.s)?;
    d.set_item("episodes", rep.episodes)?;
    d.set_item("shield", shield.is_some())?;
    d.set_item("shield_settings", shield.map(|c| c.to_string()))?;
    Ok(d)
}

/// The Rust actor's greedy rollout with no Python in the loop (a reference
/// for tests and diagnostics): `steps` steps of `VecEnv(task, agents,
/// worlds, obstacles, seed)` with auto-reset, reset first, the policy acting
/// with `starts` = the previous step's truncations, exactly as
/// `Policy.act` is driven from Python. Returns float32 logits `[steps, K, N, 5]`.
#[pyfunction]
#[pyo3(signature = (path, task = "target", agents = 3, worlds = 1, obstacles = None, seed = 0, steps = 25))]
#[allow(clippy::too_many_arguments)]
pub fn rust_rollout_logits<'py>(
    py: Python<'py>,
    path: PathBuf,
    task: &str,
    agents: i64,
    worlds: i64,
    obstacles: Option<&Bound<'py, PyAny>>,
    seed: i128,
    steps: i64,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let task: Task = task.parse().map_err(|e: world_server::ConfigError| value_err(e.to_string()))?;
    let (lo, hi) = parse_obstacles(obstacles)?;
    let (n, k, steps) = (count("agents", agents)?, count("worlds", worlds)?, count("steps", steps)?);
    let cfg = EnvConfig { obstacles_min: lo, obstacles_max: hi, ..EnvConfig::new(task, n, hi) };
    let spec = WorldsSpec {
        cfg,
        worlds: k,
        first_world: 0,
        seed: u64_arg("seed", seed)?,
        obs_mode: world_server::ObsMode::Local,
        autoreset: true,
    };
    let mut r = py.detach(|| runner_from_path(&path))?;
    let l = py.detach(|| crate::runner::greedy_rollout(&mut r, spec, steps)).map_err(value_err)?;
    let a = numpy::ndarray::Array::from_shape_vec(vec![steps, k, n, NUM_ACTIONS], l)
        .map_err(|e| value_err(e.to_string()))?;
    Ok(PyArrayDyn::from_owned_array(py, a))
}

/// `informarl._core`: the Rust side of the `informarl` package.
#[pymodule(name = "_core")]
mod core_module {
    #[pymodule_export]
    use super::{load_policy, rust_rollout_logits, trainer_eval, PyGraph, PyPolicy, PyVecEnv};
    use pyo3::prelude::*;

    #[pymodule_init]
    fn init(m: &Bound<'_, PyModule>) -> PyResult<()> {
        m.add("EVAL_SEED_OFFSET", crate::EVAL_SEED_OFFSET)?;
        m.add("NODE_DIM", super::NODE_DIM)?;
        m.add("EDGE_DIM", super::EDGE_DIM)?;
        m.add("NUM_ACTIONS", super::NUM_ACTIONS)?;
        m.add("NOT_AGENT", super::NOT_AGENT)?;
        m.add("TASKS", super::Task::ALL.iter().map(|t| t.name()).collect::<Vec<_>>())?;
        m.add("OBS_MODES", world_server::ObsMode::ALL.map(|m| m.name()).to_vec())?;
        m.add("__version__", env!("CARGO_PKG_VERSION"))?;
        Ok(())
    }
}

/// The contact shield's settings from their text form, the keyword `arg` (`None`:
/// the defaults); a bad one is a `ValueError` naming `arg` and the fault.
fn parse_shield_settings(arg: &str, text: Option<&str>) -> PyResult<ShieldConfig> {
    text.map_or(Ok(ShieldConfig::default()), |t| t.parse().map_err(|e: String| value_err(format!("{arg}: {e}"))))
}
