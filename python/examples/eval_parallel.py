"""Run a trained policy in the PettingZoo environment and print the paper's
metrics (S%, T, #col, reward): the same episodes as

    trainer eval --checkpoint CHECKPOINT --episodes N --seed S

Evaluation episode w of `trainer eval --seed S` is world w, episode 1, of run
seed S + EVAL_SEED_OFFSET; greedy actions; the GRU state reset at each
episode start. Trains nothing.

    python python/examples/eval_parallel.py [--checkpoint PATH] [--episodes 100] [--seed 1]
"""

import argparse
import pathlib

import numpy as np

import informarl

DEFAULT = pathlib.Path(__file__).resolve().parents[2] / "trainer" / "assets" / "target-n3-trained.safetensors"


def evaluate(checkpoint, episodes=100, seed=1):
    """Means over `episodes` greedy episodes: {"reward", "T", "col", "S", "episodes"}."""
    policy = informarl.load_policy(checkpoint)
    cfg = policy.env_config
    env = informarl.parallel_env(
        task=cfg["task"],
        agents=cfg["agents"],
        obstacles=(cfg["obstacles_min"], cfg["obstacles_max"]),
        obs_mode=policy.obs_mode,
        episode_len=cfg["episode_len"],
        sensing_radius=cfg["sensing_radius"],
        spawn_scale=cfg["spawn_scale"],
        nbd_dist=cfg["nbd_dist"],
        max_nbd_entities=cfg["max_nbd_entities"],
    )
    results = []
    for w in range(episodes):
        obs, _ = env.reset(seed=seed + informarl.EVAL_SEED_OFFSET, options={"world": w, "episode": 1})
        policy.reset()
        while env.agents:
            obs, _, _, _, infos = env.step(policy.act_parallel(obs))
        results.append(infos["agent_0"]["episode"])
    f32 = lambda key: np.array([r[key] for r in results], dtype=np.float32)
    return {
        "reward": float(f32("reward").mean(dtype=np.float32)),
        "T": float(f32("T").mean(dtype=np.float32)),
        "col": float(f32("col").mean(dtype=np.float32)),
        "S": 100.0 * sum(r["success"] for r in results) / episodes,
        "episodes": episodes,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    r = evaluate(a.checkpoint, a.episodes, a.seed)
    print(f"{'reward':>10} {'T':>6} {'#col':>7} {'S%':>6} {'episodes':>9}")
    print(f"{r['reward']:>10.2f} {r['T']:>6.2f} {r['col']:>7.2f} {r['S']:>6.1f} {r['episodes']:>9}")


if __name__ == "__main__":
    main()
