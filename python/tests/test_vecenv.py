"""informarl.VecEnv: shapes, semantics, determinism, the graph, bad input."""

import threading

import numpy as np
import pytest

import informarl


def _rand_actions(rng, k, n):
    return rng.integers(0, 5, size=(k, n), dtype=np.uint8)


@pytest.mark.parametrize("task", informarl.TASKS)
@pytest.mark.parametrize(
    "mode,width",
    [("local", 6), ("global", 6 + 2 * (2 * 3 + 2)), ("global-no-goals", 6 + 2 * (3 + 2)), ("nbd", 6 + 2 * 3)],
)
def test_shapes_and_dtypes(task, mode, width):
    env = informarl.VecEnv(task, 4, worlds=5, obstacles=(0, 2), obs_mode=mode, seed=3)
    assert (env.worlds, env.agents, env.obs_dim, env.obs_mode, env.task) == (5, 4, width, mode, task)
    obs, info = env.reset()
    assert obs.shape == (5, 4, width) and obs.dtype == np.float32
    assert isinstance(info["graph"], informarl.Graph)
    obs, rew, term, trunc, info = env.step(np.zeros((5, 4), np.int64))
    assert obs.shape == (5, 4, width) and rew.shape == (5, 4) and rew.dtype == np.float32
    assert term.dtype == np.bool_ and trunc.dtype == np.bool_ and term.shape == trunc.shape == (5,)
    assert not term.any() and not trunc.any()
    # Every agent of a world receives the shared team reward.
    assert np.all(rew == rew[:, :1])
    assert env.config["task"] == task and env.config["obstacles_max"] == 2


def test_local_observation_matches_the_graph_view():
    env = informarl.VecEnv("target", 3, worlds=4, seed=1)
    obs, _ = env.reset()
    eg = env.entity_graph()
    for w in range(4):
        x = eg["x"][eg["ptr"][w] : eg["ptr"][w] + 3]
        assert np.array_equal(obs[w, :, :4], x[:, :4])
        assert np.allclose(obs[w, :, 4:6], x[:, 4:6] - x[:, 2:4])


@pytest.mark.parametrize("autoreset", [True, False])
def test_time_limit_metrics_and_autoreset(autoreset):
    k, n = 6, 3
    env = informarl.VecEnv("target", n, worlds=k, seed=9, autoreset=autoreset, graph=False)
    env.reset()
    rng = np.random.default_rng(0)
    ret = np.zeros(k, np.float32)
    for t in range(1, 26):
        obs, rew, term, trunc, info = env.step(_rand_actions(rng, k, n))
        ret += rew[:, 0]
        assert np.all(trunc == (t == 25))
        if t < 25:
            assert "episode" not in info
            assert np.all(env.metrics()["steps"] == t)
    ep = info["episode"]
    assert np.array_equal(ep["world"], np.arange(k)) and np.array_equal(ep["episode"], np.zeros(k))
    assert np.allclose(ep["reward"], ret, rtol=1e-6, atol=1e-4)
    assert ep["success"].dtype == np.bool_ and np.all((ep["T"] > 0) & (ep["T"] <= 1))
    m = env.metrics()
    if autoreset:
        # The returned observation is already the next episode's first.
        assert np.all(m["episode"] == 1) and np.all(m["steps"] == 0)
        env.step(np.zeros((k, n), np.uint8))
    else:
        assert np.all(m["steps"] == 25) and np.allclose(m["reward"], ep["reward"])
        with pytest.raises(ValueError, match="reset"):
            env.step(np.zeros((k, n), np.uint8))
        env.reset()
        assert np.all(env.metrics()["episode"] == 1)


def test_worlds_are_deterministic_and_independent_of_k():
    rng = np.random.default_rng(4)
    acts = _rand_actions(rng, 8 * 30, 3).reshape(30, 8, 3)
    big = informarl.VecEnv("formation", 3, worlds=8, seed=21, obstacles=2)
    one = informarl.VecEnv("formation", 3, worlds=1, seed=21, obstacles=2, first_world=5)
    again = informarl.VecEnv("formation", 3, worlds=8, seed=21, obstacles=2)
    ob, _ = big.reset()
    oo, _ = one.reset()
    oa, _ = again.reset()
    assert np.array_equal(ob[5:6], oo) and np.array_equal(ob, oa)
    for t in range(30):
        ob, rb, _, tb, ib = big.step(acts[t])
        oo, ro, _, to, io = one.step(acts[t, 5:6])
        oa, ra, _, ta, ia = again.step(acts[t])
        assert np.array_equal(ob[5:6], oo) and np.array_equal(rb[5:6], ro)
        assert np.array_equal(ob, oa) and np.array_equal(rb, ra)
        assert np.array_equal(ib["graph"].feat, ia["graph"].feat)
    other = informarl.VecEnv("formation", 3, worlds=8, seed=22, obstacles=2)
    assert not np.array_equal(other.reset()[0], big.reset(seed=21)[0])


def test_seeded_and_numbered_resets():
    env = informarl.VecEnv("line", 3, worlds=3, seed=2)
    e0, _ = env.reset()
    e1, _ = env.reset()
    assert not np.array_equal(e0, e1)
    assert np.array_equal(env.reset(seed=2)[0], e0)
    assert np.array_equal(env.reset(episode=1)[0], e1)
    assert env.seed == 2
    assert not np.array_equal(env.reset(seed=3)[0], e0) and env.seed == 3


@pytest.mark.parametrize("task,n,m", [("target", 3, 3), ("coverage", 5, 2), ("target", 30, 10)])
def test_graph_csr_is_valid(task, n, m):
    k = 4
    env = informarl.VecEnv(task, n, worlds=k, obstacles=m, seed=6)
    _, info = env.reset()
    for _ in range(3):
        _, _, _, _, info = env.step(np.full((k, n), 1, np.uint8))
    g = info["graph"]
    assert (g.worlds, g.agents) == (k, n)
    off = g.offsets
    assert off.dtype == np.uint32 and off.shape == (k * n + 1,) and off[0] == 0 and off[-1] == g.edges
    assert np.all(np.diff(off.astype(np.int64)) >= 0)
    assert g.src_agent.dtype == np.uint32 and g.src_type.dtype == np.uint8
    assert g.feat.shape == (g.edges, 6) and g.feat.dtype == np.float32 and g.dist.shape == (g.edges,)
    recv = np.repeat(np.arange(k * n), np.diff(off.astype(np.int64)))
    is_agent = g.src_agent != informarl.NOT_AGENT
    assert np.array_equal(is_agent, g.src_type == 0)
    assert np.all(g.src_agent[is_agent] // n == recv[is_agent] // n), "senders are agents of the same world"
    assert np.all(g.src_agent[is_agent] != recv[is_agent])
    assert np.allclose(g.dist, np.linalg.norm(g.feat[:, 2:4], axis=1), atol=1e-6) and np.all(g.dist < 1.0)
    # The entity graph has exactly these edges, in this order.
    eg = env.entity_graph()
    assert eg["edge_index"].shape == (2, g.edges) and eg["edge_index"].dtype == np.int64
    assert np.array_equal(eg["edge_attr"][:, :6], g.feat) and np.array_equal(eg["edge_attr"][:, 6], g.dist)
    assert np.array_equal(eg["edge_index"][1], eg["ptr"][recv // n] + recv % n)
    assert np.array_equal(eg["batch"][eg["edge_index"][0]], recv // n)
    assert eg["ptr"][-1] == eg["x"].shape[0] == eg["batch"].shape[0]


def test_arrays_are_fresh_each_step():
    env = informarl.VecEnv("target", 3, worlds=2, seed=0)
    o0, _ = env.reset()
    keep = o0.copy()
    o1, *_ = env.step(np.ones((2, 3), np.uint8))
    assert np.array_equal(o0, keep), "a later step must not overwrite an earlier step's arrays"
    assert not np.shares_memory(o0, o1)


def test_stepping_from_threads_matches_sequential():
    def run(env, out):
        rng = np.random.default_rng(1)
        env.reset()
        for _ in range(50):
            o, *_ = env.step(_rand_actions(rng, 64, 3))
        out.append(o)

    seq = []
    run(informarl.VecEnv("target", 3, worlds=64, seed=8), seq)
    outs = [[], []]
    threads = [threading.Thread(target=run, args=(informarl.VecEnv("target", 3, worlds=64, seed=8), outs[i])) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
        assert not t.is_alive()
    assert np.array_equal(outs[0][0], seq[0]) and np.array_equal(outs[1][0], seq[0])


@pytest.mark.parametrize(
    "actions,exc,words",
    [
        (np.zeros((2, 3), np.float64), TypeError, "expected integers"),
        (np.zeros((2, 3), np.bool_), TypeError, "expected integers"),
        (np.zeros((3, 2), np.uint8), ValueError, "expected shape (2, 3)"),
        (np.zeros((2, 3, 1), np.int64), ValueError, "got (2, 3, 1)"),
        (np.array([[0, 1, 2], [3, 4, 5]]), ValueError, "actions[1, 2] = 5"),
        (np.array([[0, -1, 2], [3, 4, 0]], np.int32), ValueError, "actions[0, 1] = -1"),
        (np.array([0, 1, 2, 3, 4, 300], np.int64), ValueError, "actions[1, 2] = 300"),
        ("left", TypeError, "got a str"),
        (None, TypeError, "expected integers"),
    ],
)
def test_bad_actions_raise_clear_exceptions(actions, exc, words):
    env = informarl.VecEnv("target", 3, worlds=2)
    env.reset()
    with pytest.raises(exc) as e:
        env.step(actions)
    assert words in str(e.value)
    env.step([[0, 1, 2], [3, 4, 0]])  # lists work; the env is unharmed
    env.step(np.arange(6, dtype=np.uint8)[::-1] % 5)  # non-contiguous views work


@pytest.mark.parametrize(
    "kwargs,exc,words",
    [
        (dict(task="circle"), ValueError, "unknown task `circle`"),
        (dict(agents=0), ValueError, "agents: must be at least 1"),
        (dict(agents=-2), ValueError, "agents: must be >= 0"),
        (dict(worlds=0), ValueError, "worlds: must be at least 1"),
        (dict(obstacles=(4, 2)), ValueError, "obstacles_min"),
        (dict(obstacles="many"), TypeError, "obstacles"),
        (dict(obs_mode="pixels"), ValueError, "unknown observation mode"),
        (dict(sensing_radius=-1.0), ValueError, "sensing_radius"),
        (dict(sensing_radius=float("nan")), ValueError, "sensing_radius"),
        (dict(episode_len=0), ValueError, "episode_len"),
        (dict(seed=-1), ValueError, "seed"),
    ],
)
def test_bad_configs_raise_clear_exceptions(kwargs, exc, words):
    with pytest.raises(exc) as e:
        informarl.VecEnv(**kwargs)
    assert words in str(e.value)


@pytest.mark.parametrize("obstacles,lo,hi", [(2, 2, 2), ((0, 4), 0, 4), ([1, 3], 1, 3), ("0..5", 0, 5)])
def test_obstacle_counts_are_drawn_in_the_given_range(obstacles, lo, hi):
    env = informarl.VecEnv("target", 3, worlds=64, obstacles=obstacles, seed=1)
    assert (env.config["obstacles_min"], env.config["obstacles_max"]) == (lo, hi)
    env.reset()
    counts = env.entity_graph()["ptr"]
    m = np.diff(counts) - 6  # nodes per world minus agents and goals
    assert m.min() >= lo and m.max() <= hi and (lo == hi or m.min() < m.max())


def test_step_before_reset_and_bad_reset_arguments():
    env = informarl.VecEnv("target", 3, worlds=2)
    with pytest.raises(ValueError, match="reset"):
        env.step(np.zeros((2, 3), np.uint8))
    with pytest.raises(ValueError, match="episode"):
        env.reset(episode=-3)
    with pytest.raises(ValueError, match="unknown observation mode"):
        env.observe_mode("pixels")
    env.reset()
    assert env.observe_mode("global").shape == (2, 3, 6 + 2 * (4 + 3))


def test_shield_keeps_safe_greedy_actions_and_refuses_bad_input():
    """VecEnv.shield: the greedy action where nothing is near (one agent, no
    obstacles), a changed action for an agent driven into another, clear
    errors for bad logits, another task or no reset."""
    env = informarl.VecEnv("target", 1, worlds=3, obstacles=0, seed=5)
    env.reset()
    logits = np.zeros((3, 1, 5), np.float32)
    logits[:, 0, 1] = 3.0  # all prefer +x, nothing to meet
    assert env.shield(logits).tolist() == [[1], [1], [1]]
    # Two agents in one world, each preferring to move straight at the other,
    # step after step: the shield has to change some of those moves.
    env2 = informarl.VecEnv("target", 2, worlds=1, obstacles=0, seed=7)
    obs, _ = env2.reset()  # a local observation starts [v (2), p (2), ...]
    changed = 0
    for _ in range(10):
        p = obs[0, :, 2:4]
        logits = np.zeros((1, 2, 5), np.float32)
        for i, j in [(0, 1), (1, 0)]:
            dx, dy = p[j] - p[i]
            a = (1 if dx > 0 else 2) if abs(dx) > abs(dy) else (3 if dy > 0 else 4)
            logits[0, i, a] = 3.0
        acts = env2.shield(logits)
        changed += int((acts != logits.argmax(-1)).sum())
        obs, *_ = env2.step(acts)
    assert changed > 0
    with pytest.raises(ValueError, match=r"expected shape \(3, 1, 5\)"):
        env.shield(np.zeros((3, 2, 5), np.float32))
    with pytest.raises(TypeError, match="3 dimensions"):
        env.shield(np.zeros((3, 5), np.float32))
    bad = np.zeros((3, 1, 5), np.float32)
    bad[1, 0, 2] = np.nan
    with pytest.raises(ValueError, match="world 1, agent 0"):
        env.shield(bad)
    with pytest.raises(ValueError, match="target"):
        cov = informarl.VecEnv("coverage", 2, worlds=1)
        cov.reset()
        cov.shield(np.zeros((1, 2, 5), np.float32))
    fresh = informarl.VecEnv("target", 1, worlds=1)
    with pytest.raises(ValueError, match="reset"):
        fresh.shield(np.zeros((1, 1, 5), np.float32))
    with pytest.raises(ValueError, match="settings: unknown shield setting `zone`"):
        env.shield(np.zeros((3, 1, 5), np.float32), "zone=0.2")
