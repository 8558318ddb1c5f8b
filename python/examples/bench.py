"""Env-steps per second of informarl.VecEnv from Python, the case of
`world-server bench` (Target, N agents, N obstacles, K worlds, random
actions from a pre-drawn pool, every step also builds the graph, resets
included), and of VMAS / JaxMARL's MPE on the same machine when they are
installed. One env-step = one world advanced one step. Medians of trials.

    python python/examples/bench.py [--worlds 128 1024] [--agents 3] [--trials 5] [--seconds 0.5] [--json]
"""

import argparse
import json
import statistics
import time

import numpy as np

POOL = 37  # pre-drawn action steps (prime, as world-server bench)


def timed(step, k, seconds, trials, batch=25):
    """Median env-steps/s of `step()` (one call = `k` env-steps) over trials of >= `seconds`."""
    for _ in range(5):  # warm-up (and compilation)
        step()
    rates = []
    for _ in range(trials):
        n, t0 = 0, time.perf_counter()
        while True:
            for _ in range(batch):
                step()
            n += batch
            dt = time.perf_counter() - t0
            if dt >= seconds:
                break
        rates.append(n * k / dt)
    return statistics.median(rates)


def bench_informarl(k, n, seconds, trials, graph=True):
    import informarl

    env = informarl.VecEnv("target", n, worlds=k, obstacles=n, seed=1, graph=graph, autoreset=True)
    env.reset()
    pool = np.random.default_rng(99).integers(0, 5, size=(POOL, k, n), dtype=np.uint8)
    it = [0]

    def step():
        env.step(pool[it[0] % POOL])
        it[0] += 1

    return timed(step, k, seconds, trials)


def bench_vmas(k, n, seconds, trials):
    import torch
    import vmas

    torch.set_num_threads(1)
    env = vmas.make_env("simple_spread", num_envs=k, device="cpu", continuous_actions=False, n_agents=n, seed=1)
    env.reset()
    pool = torch.randint(0, 5, (POOL, n, k, 1))
    it = [0]

    def step():
        p = pool[it[0] % POOL]
        env.step([p[i] for i in range(n)])
        it[0] += 1
        if it[0] % 25 == 0:
            env.reset()

    return timed(step, k, seconds, trials)


def bench_jaxmarl(k, n, seconds, trials, scan=1):
    """`scan` steps per jitted call (lax.scan): 1 = stepped from Python like the
    others; larger = JaxMARL's own rollout loop on the device."""
    import os

    # One thread, like the others (set before jax is first imported).
    os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    import jax
    import jaxmarl

    env = jaxmarl.make("MPE_simple_spread_v3", num_agents=n, num_landmarks=n)
    _, state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), k))

    def one_step(state, key):
        ka, ks = jax.random.split(key)
        acts = {a: jax.random.randint(jax.random.fold_in(ka, i), (k,), 0, 5) for i, a in enumerate(env.agents)}
        _, state, rew, _, _ = jax.vmap(env.step)(jax.random.split(ks, k), state, acts)  # auto-resets
        return state, rew[env.agents[0]]

    @jax.jit
    def run(state, key):
        state, rew = jax.lax.scan(one_step, state, jax.random.split(key, scan))
        return state, rew

    holder = [state, jax.random.PRNGKey(1)]

    def call():
        holder[1], sub = jax.random.split(holder[1])
        holder[0], rew = run(holder[0], sub)
        rew.block_until_ready()

    return timed(call, k * scan, seconds, trials, batch=1)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, nargs="+", default=[128, 1024])
    ap.add_argument("--agents", type=int, default=3)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=0.5)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    cases = [
        ("informarl VecEnv (obs + graph)", lambda k: bench_informarl(k, a.agents, a.seconds, a.trials, True)),
        ("informarl VecEnv (obs only)", lambda k: bench_informarl(k, a.agents, a.seconds, a.trials, False)),
        ("VMAS simple_spread (torch CPU, 1 thread)", lambda k: bench_vmas(k, a.agents, a.seconds, a.trials)),
        ("JaxMARL MPE_simple_spread_v3 (jit, vmap, 1 step/call)", lambda k: bench_jaxmarl(k, a.agents, a.seconds, a.trials)),
        ("JaxMARL MPE_simple_spread_v3 (jit, vmap, scan 100)", lambda k: bench_jaxmarl(k, a.agents, a.seconds, a.trials, 100)),
    ]
    for name, fn in cases:
        for k in a.worlds:
            try:
                rate = fn(k)
            except ImportError as e:
                print(f"{name}: not installed ({e.name})")
                break
            if a.json:
                print(json.dumps({"case": name, "agents": a.agents, "worlds": k, "env_steps_per_s": rate}))
            else:
                print(f"{name:<52} N={a.agents} K={k:<5} {rate:>12,.0f} env-steps/s")


if __name__ == "__main__":
    main()
