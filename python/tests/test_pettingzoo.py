"""informarl.parallel_env against PettingZoo's own API and seed tests, and
what those tests leave out: spaces, metrics, seeding, the graph, bad input."""

import warnings

import numpy as np
import pytest
from gymnasium.spaces import GraphInstance
from pettingzoo.test import parallel_api_test, parallel_seed_test

import informarl

MODES = ("graph", "local", "global", "global-no-goals", "nbd")
CASES = [(t, m) for t in informarl.TASKS for m in MODES]


@pytest.mark.parametrize("task,mode", CASES)
def test_pettingzoo_parallel_api_test(task, mode):
    env = informarl.parallel_env(task=task, agents=3, obstacles=(1, 3), obs_mode=mode)
    with warnings.catch_warnings():
        # The API test reports several problems as warnings only: fail on them.
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=100)


@pytest.mark.parametrize("task,mode", CASES)
def test_pettingzoo_parallel_seed_test(task, mode):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_seed_test(lambda: informarl.parallel_env(task=task, agents=4, obstacles=2, obs_mode=mode))


def _episode(env, seed, actions_seed=0, options=None):
    """(reset obs, [step outputs]) of one episode with seeded random actions."""
    rng = np.random.default_rng(actions_seed)
    obs, infos = env.reset(seed=seed, options=options)
    steps = []
    while env.agents:
        acts = {a: int(rng.integers(5)) for a in env.agents}
        steps.append(env.step(acts))
    return obs, steps


def _flat(o):
    """Every array of an observation, in a fixed order."""
    if isinstance(o, dict):
        g = o["graph"]
        return [o["obs"], g.nodes, g.edges, g.edge_links]
    return [o]


def _same(a, b):
    fa, fb = _flat(a), _flat(b)
    return len(fa) == len(fb) and all(x.shape == y.shape and x.dtype == y.dtype and np.array_equal(x, y) for x, y in zip(fa, fb))


@pytest.mark.parametrize("task,mode", CASES)
def test_observations_lie_in_their_spaces_and_metrics_close_the_episode(task, mode):
    env = informarl.parallel_env(task=task, agents=3, obstacles=(0, 4), obs_mode=mode)
    obs, steps = _episode(env, seed=3)
    assert len(steps) == 25
    for o_dict in [obs] + [s[0] for s in steps]:
        assert set(o_dict) == set(env.possible_agents)
        for a, o in o_dict.items():
            assert env.observation_space(a).contains(o), (a, o)
    ret = 0.0
    for i, (o, rew, term, trunc, info) in enumerate(steps):
        last = i == len(steps) - 1
        assert not any(term.values())
        assert all(v == last for v in trunc.values())
        r = set(rew.values())
        assert len(r) == 1, "the reward is the shared team reward"
        ret = np.float32(ret) + np.float32(r.pop())
        if not last:
            assert all(v == {} for v in info.values())
    ep = steps[-1][4]
    for a in env.possible_agents:
        m = ep[a]["episode"]
        assert set(m) == {"reward", "T", "col", "success"}
        assert m["reward"] == pytest.approx(float(ret), rel=1e-6, abs=1e-4)
        assert 0.0 < m["T"] <= 1.0 and m["col"] >= 0 and isinstance(m["success"], bool)
    assert env.agents == []


@pytest.mark.parametrize("mode", MODES)
def test_seeds_reproduce_exactly_and_differ_between_seeds(mode):
    mk = lambda: informarl.parallel_env(task="coverage", agents=3, obstacles=3, obs_mode=mode)
    a, b = mk(), mk()
    oa, sa = _episode(a, seed=11)
    ob, sb = _episode(b, seed=11)
    for ag in a.possible_agents:
        assert _same(oa[ag], ob[ag])
        for x, y in zip(sa, sb):
            assert _same(x[0][ag], y[0][ag]) and x[1][ag] == y[1][ag]
    oc, _ = _episode(mk(), seed=12)
    assert not _same(oa["agent_0"], oc["agent_0"])
    # reset() without a seed starts the next episode; a seeded reset goes back.
    o_next, _ = _episode(a, seed=None)
    assert not _same(o_next["agent_0"], oa["agent_0"])
    o_again, _ = _episode(a, seed=11)
    assert _same(o_again["agent_0"], oa["agent_0"])


def test_options_select_the_world_and_episode_of_a_vec_env():
    env = informarl.parallel_env(task="target", agents=3, obstacles=3, obs_mode="local")
    vec = informarl.VecEnv("target", 3, worlds=6, obstacles=3, seed=5, graph=False)
    want, _ = vec.reset(episode=2)
    for w in (0, 4):
        obs, _ = env.reset(seed=5, options={"world": w, "episode": 2})
        got = np.stack([obs[a] for a in env.possible_agents])
        assert np.array_equal(got, want[w])
    # Unknown option keys are ignored (PettingZoo's API test passes one).
    env.reset(seed=0, options={"options": 1})


def test_graph_observation_is_pyg_ready_and_consistent():
    env = informarl.parallel_env(task="target", agents=4, obstacles=3, obs_mode="graph")
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step({a: 1 for a in env.agents})
    g = obs["agent_0"]["graph"]
    assert isinstance(g, GraphInstance) and g is obs["agent_3"]["graph"]
    x, ea, links = g.nodes, g.edges, g.edge_links
    assert x.dtype == np.float32 and ea.dtype == np.float32 and links.dtype == np.int64
    assert x.shape == (4 + 4 + 3, 9) and ea.shape[1] == 7 and links.shape == (ea.shape[0], 2)
    assert ea.shape[0] > 0
    src, dst = links[:, 0], links[:, 1]
    assert np.all(dst < 4), "receivers are agents"
    assert np.all(src != dst)
    # Edge features follow from the two nodes: [v_j - v_i, p_j - p_i, g_j - p_i], |p_j - p_i|.
    want = np.concatenate([x[src, 0:4] - x[dst, 0:4], x[src, 4:6] - x[dst, 2:4]], axis=1)
    assert np.array_equal(ea[:, :6], want)
    assert np.allclose(ea[:, 6], np.linalg.norm(ea[:, 2:4], axis=1), atol=1e-6)
    assert np.all(ea[:, 6] < 1.0)
    # Node i is agent i with its local observation [v, p, g - p].
    for i in range(4):
        o = obs[f"agent_{i}"]["obs"]
        assert np.array_equal(o[:4], x[i, :4]) and np.allclose(o[4:6], x[i, 4:6] - x[i, 2:4])
    assert np.array_equal(x[:, 6:].sum(axis=1), np.ones(11))
    edge_index = links.T  # PyTorch Geometric's [2, E]
    assert edge_index.shape == (2, ea.shape[0])


@pytest.mark.parametrize(
    "actions,exc,words",
    [
        ({"agent_0": 0, "agent_1": 0}, ValueError, "no action for ['agent_2']"),
        ({"agent_0": 0, "agent_1": 0, "agent_2": 0, "agent_9": 1}, ValueError, "unknown agents"),
        ({"agent_0": 5, "agent_1": 0, "agent_2": 0}, ValueError, "agent_0: 5 is not an action"),
        ({"agent_0": -1, "agent_1": 0, "agent_2": 0}, ValueError, "-1 is not an action"),
        ({"agent_0": 1.5, "agent_1": 0, "agent_2": 0}, TypeError, "expected an integer"),
        ({"agent_0": True, "agent_1": 0, "agent_2": 0}, TypeError, "bool"),
        ({"agent_0": "up", "agent_1": 0, "agent_2": 0}, TypeError, "expected an integer"),
        ([0, 1, 2], TypeError, "expected a dict"),
    ],
)
def test_bad_actions_raise_clear_exceptions(actions, exc, words):
    env = informarl.parallel_env(obs_mode="local")
    env.reset(seed=0)
    with pytest.raises(exc) as e:
        env.step(actions)
    assert words in str(e.value)
    # The env is still usable afterwards.
    env.step({a: np.int64(2) for a in env.agents})


def test_bad_construction_and_stepping_after_the_end():
    with pytest.raises(ValueError, match="unknown task"):
        informarl.parallel_env(task="circle")
    with pytest.raises(ValueError, match="obs_mode"):
        informarl.parallel_env(obs_mode="pixels")
    with pytest.raises(ValueError, match="agents"):
        informarl.parallel_env(agents=0)
    with pytest.raises(ValueError, match="render"):
        informarl.parallel_env(render_mode="human")
    env = informarl.parallel_env(episode_len=2, obs_mode="nbd")
    with pytest.raises(ValueError, match="reset"):
        env.step({})
    env.reset(seed=1)
    env.step({a: 0 for a in env.agents})
    *_, infos = env.step({a: 0 for a in env.agents})
    assert "episode" in infos["agent_1"]
    with pytest.raises(ValueError, match="episode is over"):
        env.step({})
