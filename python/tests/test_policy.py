"""informarl.load_policy: agreement with an independent NumPy forward pass
written from python/README.md, with the Rust eval (trainer eval), the GRU
state handling, and clear exceptions for bad checkpoints and inputs."""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import safetensors.numpy

import informarl
import reference as ref

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "python" / "examples"
sys.path.insert(0, str(EXAMPLES))


def _run(policy, env, steps, fn):
    """Greedy steps of `env`, calling fn(t, obs, graph, starts, actions) before each step."""
    obs, info = env.reset()
    policy.reset()
    starts = None
    for t in range(steps):
        actions = policy.act(obs, info["graph"], starts)
        fn(t, obs, info["graph"], starts, actions)
        obs, _, _, starts, info = env.step(actions)


@pytest.mark.parametrize(
    "task,n,m,k,steps",
    [("target", 3, 3, 32, 60), ("target", 7, 5, 8, 30), ("coverage", 4, 0, 8, 30), ("line", 20, 10, 4, 30)],
)
def test_logits_agree_with_the_rust_actor(asset, task, n, m, k, steps):
    """Policy.act on VecEnv outputs (NumPy arrays in and out, the state kept
    per agent, starts = the previous step's truncations) against the Rust
    actor run on the same worlds with no Python in the loop."""
    policy = informarl.load_policy(asset)
    env = informarl.VecEnv(task, n, worlds=k, obstacles=m, seed=5)
    rust = informarl._core.rust_rollout_logits(str(asset), task, n, k, m, 5, steps)
    assert rust.shape == (steps, k, n, 5)
    diffs = []
    _run(policy, env, steps, lambda t, *_: diffs.append(float(np.abs(policy.logits - rust[t]).max())))
    assert max(diffs) <= 1e-5, max(diffs)


@pytest.mark.parametrize("task,n,m", [("target", 3, 3), ("target", 7, 5), ("coverage", 4, 0), ("formation", 5, 2)])
def test_logits_agree_with_a_numpy_forward_pass(asset, task, n, m):
    """The documented forward pass (tests/reference.py, float64) against the
    Rust actor (float32). One step at a time from the Rust state the logits
    agree to 5e-5 relative (floor 1); threading the reference's own state
    through whole episodes (resets included) to 2e-4. (float32 rounding
    through the LayerNorms is what separates them: measured 6e-6 at N = 3 and
    up to 2e-5 at N = 5..7; in crowded worlds far from the training
    distribution, N = 20, it reaches 1e-3, while Rust and Python agree
    exactly there: test above.)"""
    p, cfg = ref.load(asset)
    policy = informarl.load_policy(asset)
    k = 16
    env = informarl.VecEnv(task, n, worlds=k, obstacles=m, seed=3)
    own = {"h": np.zeros((k, n, cfg["hidden"]))}
    prev = {"h": np.zeros((k, n, cfg["hidden"]), np.float32)}
    worst = {"step": 0.0, "traj": 0.0, "h": 0.0}

    def check(t, obs, graph, starts, actions):
        h_in = prev["h"].copy()
        if starts is not None:
            h_in[starts] = 0
            own["h"][starts] = 0
        l1, h1 = ref.actor_step(p, cfg, obs, graph, h_in)
        worst["step"] = max(worst["step"], float((np.abs(policy.logits - l1) / np.maximum(1.0, np.abs(l1))).max()))
        worst["h"] = max(worst["h"], float(np.abs(policy.state - h1).max()))
        lt, own["h"] = ref.actor_step(p, cfg, obs, graph, own["h"])
        worst["traj"] = max(worst["traj"], float((np.abs(policy.logits - lt) / np.maximum(1.0, np.abs(lt))).max()))
        # Greedy = argmax, first maximum, wherever the top two logits are apart.
        top2 = np.sort(l1, axis=-1)[..., -2:]
        clear = top2[..., 1] - top2[..., 0] > 1e-3
        assert np.array_equal(actions[clear], np.argmax(l1, axis=-1)[clear])
        prev["h"] = policy.state

    _run(policy, env, 60, check)
    assert worst["step"] <= 5e-5 and worst["h"] <= 5e-5 and worst["traj"] <= 2e-4, worst


def test_forward_is_act_without_state(asset):
    policy = informarl.load_policy(asset)
    env = informarl.VecEnv("target", 3, worlds=8, seed=1)
    h = np.zeros((8, 3, policy.state_dim), np.float32)

    def check(t, obs, graph, starts, actions):
        nonlocal h
        s = np.ones(8, bool) if t == 0 else starts
        logits, h = policy.forward(obs, graph, h, s)
        assert np.array_equal(logits, policy.logits) and np.array_equal(h, policy.state)

    _run(policy, env, 30, check)
    # forward() left the policy's own state alone: act() continues from it.
    assert policy.state.shape == (8, 3, 64)


def test_state_is_reset_where_episodes_start(asset):
    a, b = informarl.load_policy(asset), informarl.load_policy(asset)
    env = informarl.VecEnv("target", 3, worlds=4, seed=2, graph=True)
    obs, info = env.reset()
    a.act(obs, info["graph"])
    for _ in range(3):
        obs, _, _, _, info = env.step(a.act(obs, info["graph"]))
    # Worlds 1 and 3 start over: their logits equal a fresh policy's, the others differ.
    starts = np.array([False, True, False, True])
    a.act(obs, info["graph"], starts)
    b.act(obs, info["graph"])
    assert np.array_equal(a.logits[starts], b.logits[starts])
    assert not np.allclose(a.logits[~starts], b.logits[~starts])
    a.reset()
    a.act(obs, info["graph"])
    assert np.array_equal(a.logits, b.logits)


def test_parallel_env_path_equals_vec_env_path(asset):
    policy = informarl.load_policy(asset)
    par = informarl.parallel_env(task="target", agents=3, obstacles=3, obs_mode="graph")
    vec = informarl.VecEnv("target", 3, worlds=1, seed=9, first_world=4, autoreset=False)
    twin = informarl.load_policy(asset)
    obs_p, _ = par.reset(seed=9, options={"world": 4, "episode": 1})
    obs_v, info = vec.reset(episode=1)
    policy.reset()
    while par.agents:
        acts_p = policy.act_parallel(obs_p)
        acts_v = twin.act(obs_v, info["graph"])
        assert np.array_equal(policy.logits, twin.logits)
        assert [acts_p[a] for a in par.possible_agents] == list(acts_v[0])
        obs_p, *_ = par.step(acts_p)
        obs_v, _, _, _, info = vec.step(acts_v)


def test_the_example_reproduces_trainer_eval(asset):
    import eval_parallel

    for episodes, seed in [(30, 1), (20, 4)]:
        ours = eval_parallel.evaluate(asset, episodes, seed)
        theirs = informarl.trainer_eval(asset, episodes=episodes, seed=seed)
        assert ours["S"] == pytest.approx(theirs["S"], rel=1e-6) and ours["episodes"] == theirs["episodes"] == episodes
        for key in ("reward", "T", "col"):
            assert ours[key] == pytest.approx(theirs[key], rel=1e-6, abs=1e-5), key
    assert theirs["S"] >= 80.0
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / "eval_parallel.py"), "--checkpoint", str(asset), "--episodes", "10"],
        capture_output=True, text=True, timeout=300, check=True,
    ).stdout
    want = informarl.trainer_eval(asset, episodes=10, seed=1)
    assert f"{want['S']:.1f}" in out.splitlines()[-1], out


def test_parameters_are_the_checkpoint_tensors(asset):
    policy = informarl.load_policy(asset)
    params = policy.parameters()
    stored = {k: v for k, v in safetensors.numpy.load_file(str(asset)).items() if k.startswith("actor.")}
    assert set(params) == set(stored)
    for name, v in stored.items():
        assert params[name].shape == v.shape and np.array_equal(params[name], v), name
    assert params["actor.gnn.conv1.query.weight"].shape == (48, 16)
    assert params["actor.rnn.weight_ih"].shape == (192, 64)
    assert policy.obs_mode == "graph" and policy.obs_dim == 6 and policy.state_dim == 64
    assert policy.env_config["task"] == "target" and policy.model_config["gnn_layers"] == 2


def test_bad_checkpoints_raise_clear_exceptions(asset, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        informarl.load_policy(tmp_path / "missing.safetensors")
    data = asset.read_bytes()
    half = tmp_path / "half.safetensors"
    half.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="half.safetensors"):
        informarl.load_policy(half)
    flipped = bytearray(data)
    flipped[-9] ^= 0x40
    (tmp_path / "flipped.safetensors").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="checksum|corrupt"):
        informarl.load_policy(tmp_path / "flipped.safetensors")
    (tmp_path / "noise.safetensors").write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(ValueError, match="safetensors"):
        informarl.load_policy(tmp_path / "noise.safetensors")
    foreign = tmp_path / "foreign.safetensors"
    safetensors.numpy.save_file({"w": np.zeros((2, 2), np.float32)}, str(foreign), metadata={"x": "y"})
    with pytest.raises(ValueError, match="metadata"):
        informarl.load_policy(foreign)
    empty_run = tmp_path / "run"
    empty_run.mkdir()
    with pytest.raises(ValueError, match="no usable checkpoint"):
        informarl.load_policy(empty_run)


def test_bad_inputs_raise_clear_exceptions(asset):
    policy = informarl.load_policy(asset)
    env = informarl.VecEnv("target", 3, worlds=2, seed=0)
    obs, info = env.reset()
    g = info["graph"]
    with pytest.raises(TypeError, match="float32"):
        policy.act(obs.astype(np.float64), g)
    with pytest.raises(TypeError, match="3 dimensions"):
        policy.act(obs.reshape(6, 6), g)
    with pytest.raises(ValueError, match="width 6"):
        policy.act(np.zeros((2, 3, 7), np.float32), g)
    with pytest.raises(ValueError, match="graph"):
        policy.act(obs)
    with pytest.raises(TypeError, match="Graph"):
        policy.act(obs, {"offsets": 1})
    with pytest.raises(ValueError, match="starts"):
        policy.act(obs, g, np.array([True, False, True]))
    with pytest.raises(TypeError, match="bool"):
        policy.act(obs, g, np.array([1, 0]))
    bad = obs.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        policy.act(bad, g)
    one = informarl.VecEnv("target", 3, worlds=1, seed=0)
    o1, i1 = one.reset()
    with pytest.raises(ValueError, match="worlds"):
        policy.act(obs, i1["graph"])  # a graph of another batch
    policy.act(obs, g)
    with pytest.raises(ValueError, match="reset"):
        policy.act(o1, i1["graph"])  # the batch changed in the middle of episodes
    policy.reset()
    assert policy.act(o1, i1["graph"]).shape == (1, 3)
    with pytest.raises(ValueError, match="shape"):
        policy.forward(o1, i1["graph"], np.zeros((1, 3, 5), np.float32))


@pytest.fixture(scope="session")
def trainer_bin():
    """The trainer binary that scripts/test.sh's cargo test builds."""
    b = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "trainer"
    if not b.is_file():
        pytest.fail(f"{b} is missing: build it with `cargo build --release -p trainer` (scripts/test.sh's cargo test does)")
    return b


@pytest.mark.parametrize("mode", ["global", "nbd", "local"])
def test_rmappo_policies_act_on_their_flat_mode(trainer_bin, tmp_path, mode):
    """A baseline checkpoint (one training iteration) reads the flat mode it
    was trained on, in VecEnv and in parallel_env, and reproduces trainer eval."""
    import eval_parallel

    run = tmp_path / f"rmappo-{mode}"
    subprocess.run(
        [str(trainer_bin), "train", "--task", "target", "--model", "rmappo", "--obs-mode", mode,
         "--env-steps", "3200", "--out", str(run), "--quiet"],
        check=True, capture_output=True, timeout=600,
    )
    policy = informarl.load_policy(run)
    assert policy.obs_mode == mode and policy.state_dim == 64
    env = informarl.VecEnv("target", 3, worlds=4, obs_mode=mode, graph=False, seed=2)
    obs, _ = env.reset()
    assert policy.obs_dim == env.obs_dim
    assert policy.act(obs).shape == (4, 3)
    with pytest.raises(ValueError, match="width"):
        policy.act(np.zeros((4, 3, env.obs_dim + 2), np.float32))
    ours = eval_parallel.evaluate(run, 20, 3)
    theirs = informarl.trainer_eval(run, episodes=20, seed=3)
    for key in ("reward", "T", "col", "S"):
        assert ours[key] == pytest.approx(theirs[key], rel=1e-6, abs=1e-5), key
    with pytest.raises(ValueError, match="obs_mode"):
        policy.act_parallel(informarl.parallel_env(obs_mode="graph").reset(seed=0)[0])


def test_trainer_eval_with_the_shield_is_trainer_eval_shield(asset, trainer_bin, tmp_path):
    """shield=True is `trainer eval --shield`: the same digits, other actions
    than without it, and refused for a task other than Target."""
    kw = dict(episodes=20, seed=2, agents=7, obstacles="0..10")
    bare = informarl.trainer_eval(asset, **kw)
    shielded = informarl.trainer_eval(asset, shield=True, **kw)
    assert bare["shield"] is False and shielded["shield"] is True
    cli = json.loads(subprocess.run(
        [str(trainer_bin), "eval", "--checkpoint", str(asset), "--episodes", "20", "--seed", "2",
         "--agents", "7", "--obstacles", "0..10", "--shield", "--json"],
        check=True, capture_output=True, text=True, timeout=300,
    ).stdout)
    for key in ("reward", "T", "col", "S"):
        assert shielded[key] == pytest.approx(cli[key], rel=1e-6, abs=1e-5), key
    assert shielded["col"] < bare["col"], (shielded, bare)
    # The Python path: the example's PettingZoo episodes through VecEnv.shield, the same digits.
    import eval_parallel

    ours = eval_parallel.evaluate(asset, 20, 2, agents=7, obstacles=(0, 10), shield=True)
    for key in ("reward", "T", "col", "S"):
        assert ours[key] == pytest.approx(shielded[key], rel=1e-6, abs=1e-5), key
    # Other settings (`--shield-settings`): the same digits on all three paths, other than the defaults'.
    wide = "goal_zone=0.3,patience=8"
    tuned = informarl.trainer_eval(asset, shield=True, shield_settings=wide, **kw)
    cli = json.loads(subprocess.run(
        [str(trainer_bin), "eval", "--checkpoint", str(asset), "--episodes", "20", "--seed", "2",
         "--agents", "7", "--obstacles", "0..10", "--shield", "--shield-settings", wide, "--json"],
        check=True, capture_output=True, text=True, timeout=300,
    ).stdout)
    ours = eval_parallel.evaluate(asset, 20, 2, agents=7, obstacles=(0, 10), shield=True, shield_settings=wide)
    for key in ("reward", "T", "col", "S"):
        assert tuned[key] == pytest.approx(cli[key], rel=1e-6, abs=1e-5), key
        assert ours[key] == pytest.approx(tuned[key], rel=1e-6, abs=1e-5), key
    assert tuned["col"] != shielded["col"], (tuned, shielded)
    assert tuned["shield_settings"] == cli["shield_settings"] and bare["shield_settings"] is None
    with pytest.raises(ValueError, match="unknown shield setting"):
        informarl.trainer_eval(asset, episodes=2, shield=True, shield_settings="zone=1")
    with pytest.raises(ValueError, match="needs shield=True"):
        informarl.trainer_eval(asset, episodes=2, shield_settings="goal_zone=0.2")
    run = tmp_path / "formation"
    subprocess.run(
        [str(trainer_bin), "train", "--task", "formation", "--env-steps", "3200", "--out", str(run), "--quiet"],
        check=True, capture_output=True, timeout=600,
    )
    with pytest.raises(ValueError, match="target"):
        informarl.trainer_eval(run, episodes=2, shield=True)
