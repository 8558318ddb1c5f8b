"""Run a trained policy in the PettingZoo environment and print the paper's
metrics (S%, T, #col, reward): the same episodes as

    trainer eval --checkpoint CHECKPOINT --episodes N --seed S [--agents M] [--obstacles A..B] [--shield]

Evaluation episode w of `trainer eval --seed S` is world w, episode 1, of run
seed S + EVAL_SEED_OFFSET; greedy actions; the GRU state reset at each
episode start. With --shield every greedy action passes through the contact
shield (`VecEnv.shield`, Target only), as `trainer eval --shield` and a swarm
with `--shield` act. Trains nothing.

    python python/examples/eval_parallel.py [--checkpoint PATH] [--episodes 100] [--seed 1]
        [--agents M] [--obstacles A..B] [--shield]
"""

import argparse
import pathlib

import numpy as np

import informarl

DEFAULT = pathlib.Path(__file__).resolve().parents[2] / "trainer" / "assets" / "target-n3-trained.safetensors"


def evaluate(checkpoint, episodes=100, seed=1, agents=None, obstacles=None, shield=False, shield_settings=None):
    """Means over `episodes` greedy episodes: {"reward", "T", "col", "S", "episodes"}.
    `agents` and `obstacles` (a count or a pair (min, max)) default to the
    checkpoint's; `shield` passes the actions through the contact shield, with
    `shield_settings` ("name=value,...", as `trainer eval --shield-settings`)."""
    policy = informarl.load_policy(checkpoint)
    cfg = policy.env_config
    env = informarl.parallel_env(
        task=cfg["task"],
        agents=cfg["agents"] if agents is None else agents,
        obstacles=(cfg["obstacles_min"], cfg["obstacles_max"]) if obstacles is None else obstacles,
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
            actions = policy.act_parallel(obs)
            if shield:
                # The shield reads the world (what each agent senses) and the step's logits.
                shielded = env.vec_env.shield(policy.logits, shield_settings)[0]
                actions = {a: int(shielded[int(a.rsplit("_", 1)[-1])]) for a in actions}
            obs, _, _, _, infos = env.step(actions)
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
    ap.add_argument("--agents", type=int, default=None, help="agents per world (default: the checkpoint's)")
    ap.add_argument("--obstacles", default=None, help="a count M or a range A..B drawn per episode (default: the checkpoint's)")
    ap.add_argument("--shield", action="store_true", help="pass the greedy actions through the contact shield (Target)")
    ap.add_argument("--shield-settings", default=None, help="with --shield: its settings, e.g. goal_zone=0.2,patience=6")
    a = ap.parse_args()
    if a.shield_settings is not None and not a.shield:
        ap.error("--shield-settings needs --shield")
    obstacles = None
    if a.obstacles is not None:
        lo, _, hi = a.obstacles.partition("..")
        try:
            obstacles = (int(lo), int(hi or lo))
        except ValueError:
            ap.error(f"--obstacles: expected a count M or a range A..B, got {a.obstacles!r}")
    try:
        r = evaluate(a.checkpoint, a.episodes, a.seed, a.agents, obstacles, a.shield, a.shield_settings)
    except ValueError as e:
        ap.error(str(e))
    print(f"{'reward':>10} {'T':>6} {'#col':>7} {'S%':>6} {'episodes':>9}")
    print(f"{r['reward']:>10.2f} {r['T']:>6.2f} {r['col']:>7.2f} {r['S']:>6.1f} {r['episodes']:>9}")


if __name__ == "__main__":
    main()
