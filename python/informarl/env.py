"""The worlds as a PettingZoo ``ParallelEnv`` (one world, stepped in Rust)."""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.spaces import GraphInstance
from pettingzoo import ParallelEnv

from ._core import EDGE_DIM, NODE_DIM, NUM_ACTIONS, VecEnv

#: Observation modes of :func:`parallel_env`.
PARALLEL_OBS_MODES = ("graph", "local", "global", "global-no-goals", "nbd")


def _action(value: Any, agent: str) -> int:
    """One agent's action as an int in 0..4, or a clear exception."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"action for {agent}: expected an integer in 0..4, got a bool ({value})")
    try:
        a = operator.index(value)
    except TypeError:
        raise TypeError(
            f"action for {agent}: expected an integer in 0..4, got {value!r} ({type(value).__name__})"
        ) from None
    if not 0 <= a < NUM_ACTIONS:
        raise ValueError(
            f"action for {agent}: {a} is not an action (expected 0..4: 0 no-op, 1 +x, 2 -x, 3 +y, 4 -y)"
        )
    return a


class InforMARLParallelEnv(ParallelEnv):
    """One InforMARL world as a PettingZoo ``ParallelEnv``.

    Agents ``agent_0 .. agent_{N-1}``, each with the action space
    ``Discrete(5)`` (0 no-op, 1 +x, 2 -x, 3 +y, 4 -y) and the shared team
    reward. Observation modes (``obs_mode``):

    - ``"graph"`` (default, InforMARL's input): a dict with ``"obs"``, the
      local observation ``[v_i, p_i, g_i - p_i]`` (6), and ``"graph"``, the
      world's agent-entity graph as a gymnasium ``GraphInstance`` (the same
      object for every agent): ``nodes`` float32 ``[P, 9]`` (``[v, p, g,
      one-hot agent/goal/obstacle]``; agent ``i`` is node ``i``, then the N
      goals, then the obstacles), ``edges`` float32 ``[E, 7]`` (``[v_j - v_i,
      p_j - p_i, g_j - p_i, |p_j - p_i|]``) and ``edge_links`` int64
      ``[E, 2]`` (sender node, receiving agent). For PyTorch Geometric:
      ``Data(x=nodes, edge_index=edge_links.T, edge_attr=edges)``.
    - ``"local"`` (6), ``"global"``, ``"global-no-goals"`` (``"global"``
      without the other agents' goals: the authors' global observation) and
      ``"nbd"``: the flat observations of the trainer's baselines (float32
      vectors).

    No task terminates; every agent is truncated after ``episode_len`` steps
    and then ``infos[agent]["episode"]`` holds the paper's metrics of the
    episode: ``reward`` (team return), ``T``, ``col``, ``success``.

    Seeding: ``reset(seed=s)`` starts episode 0 of world ``world`` of run
    seed ``s``; ``reset()`` then starts that world's next episode (a first
    ``reset()`` without any seed draws a random one). ``options`` may name
    ``"world"`` and ``"episode"`` to start exactly that episode (other keys
    are ignored): episode ``w`` of ``trainer eval --seed S`` is
    ``reset(seed=S + EVAL_SEED_OFFSET, options={"world": w, "episode": 1})``.
    """

    metadata = {"name": "informarl_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(
        self,
        task: str = "target",
        agents: int = 3,
        obstacles: int | tuple[int, int] | str = 3,
        obs_mode: str = "graph",
        episode_len: int = 25,
        sensing_radius: float = 1.0,
        spawn_scale: float = 1.0,
        nbd_dist: float = 1.0,
        max_nbd_entities: int = 3,
        world: int = 0,
        render_mode: str | None = None,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode: this environment does not render (got {render_mode!r})")
        mode = str(obs_mode).lower()
        if mode in ("neighbourhood", "neighborhood"):
            mode = "nbd"
        if mode not in PARALLEL_OBS_MODES:
            raise ValueError(f"obs_mode: unknown observation mode {obs_mode!r} (expected one of {PARALLEL_OBS_MODES})")
        self.render_mode = None
        self.obs_mode = mode
        self._graph = mode == "graph"
        self._kwargs = dict(
            task=task,
            agents=agents,
            worlds=1,
            obstacles=obstacles,
            obs_mode="local" if self._graph else mode,
            graph=False,
            autoreset=False,
            episode_len=episode_len,
            sensing_radius=sensing_radius,
            spawn_scale=spawn_scale,
            nbd_dist=nbd_dist,
            max_nbd_entities=max_nbd_entities,
        )
        self._env = VecEnv(first_world=world, **self._kwargs)
        self._seeded = False
        n = self._env.agents
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents = []
        if self._graph:
            graph = spaces.Graph(
                node_space=spaces.Box(-np.inf, np.inf, (NODE_DIM,), np.float32),
                edge_space=spaces.Box(-np.inf, np.inf, (EDGE_DIM,), np.float32),
            )
            make = lambda: spaces.Dict({"obs": spaces.Box(-np.inf, np.inf, (6,), np.float32), "graph": graph})
        else:
            make = lambda: spaces.Box(-np.inf, np.inf, (self._env.obs_dim,), np.float32)
        self.observation_spaces = {a: make() for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Space:
        """The observation space of ``agent`` (the same object on every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        """The action space of ``agent``: ``Discrete(5)`` (the same object on every call)."""
        return self.action_spaces[agent]

    @property
    def vec_env(self) -> VecEnv:
        """The underlying one-world :class:`informarl.VecEnv`."""
        return self._env

    @property
    def world(self) -> int:
        """Global index of the world this environment runs."""
        return self._env.first_world

    def _observations(self, obs: np.ndarray) -> dict:
        rows = obs[0]
        if not self._graph:
            return {a: rows[i] for i, a in enumerate(self.possible_agents)}
        eg = self._env.entity_graph()
        g = GraphInstance(nodes=eg["x"], edges=eg["edge_attr"], edge_links=eg["edge_index"].T)
        return {a: {"obs": rows[i], "graph": g} for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Starts an episode; returns ``(observations, infos)`` (see the class docs for seeding)."""
        options = options or {}
        world = options.get("world")
        episode = options.get("episode")
        if world is not None and operator.index(world) != self._env.first_world:
            self._env = VecEnv(first_world=operator.index(world), seed=self._env.seed, **self._kwargs)
        if seed is None and not self._seeded:
            seed = int(np.random.SeedSequence().entropy) % (1 << 63)
        if seed is not None:
            self._seeded = True
        obs, _ = self._env.reset(seed=seed, episode=episode)
        self.agents = self.possible_agents[:]
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, actions: dict):
        """Advances the world one step with one action per live agent; returns
        ``(observations, rewards, terminations, truncations, infos)``."""
        if not self.agents:
            raise ValueError("step(): the episode is over (or reset() was not called); call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions: expected a dict from agent name to action, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.action_spaces]
        if unknown:
            raise ValueError(f"actions: unknown agents {unknown} (agents are {self.possible_agents})")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: no action for {missing}")
        acts = np.fromiter((_action(actions[a], a) for a in self.agents), dtype=np.uint8, count=len(self.agents))
        obs, rewards, _, truncated, info = self._env.step(acts[None])
        done = bool(truncated[0])
        observations = self._observations(obs)
        rews = {a: float(rewards[0, i]) for i, a in enumerate(self.agents)}
        terms = {a: False for a in self.agents}
        truncs = {a: done for a in self.agents}
        if done:
            ep = info["episode"]
            metrics = {
                "reward": float(ep["reward"][0]),
                "T": float(ep["T"][0]),
                "col": float(ep["col"][0]),
                "success": bool(ep["success"][0]),
            }
            infos = {a: {"episode": dict(metrics)} for a in self.agents}
            self.agents = []
        else:
            infos = {a: {} for a in self.agents}
        return observations, rews, terms, truncs, infos

    def render(self) -> None:
        """This environment does not render (use ``world-server render``)."""
        return None

    def close(self) -> None:
        """Nothing to release."""


def parallel_env(**kwargs) -> InforMARLParallelEnv:
    """``informarl.parallel_env(task="target", agents=3, obstacles=3, obs_mode="graph", ...)``:
    a PettingZoo ``ParallelEnv`` over one world (see :class:`InforMARLParallelEnv`)."""
    return InforMARLParallelEnv(**kwargs)
