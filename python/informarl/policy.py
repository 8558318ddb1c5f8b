"""Trained policies: :func:`load_policy` and :class:`Policy`."""

from __future__ import annotations

import os
from types import SimpleNamespace
from typing import Any

import numpy as np

from . import _core
from ._core import NOT_AGENT


def graph_from_instance(graph: Any, agents: int) -> SimpleNamespace:
    """The CSR graph the network reads (what ``VecEnv`` returns as ``Graph``)
    from a ``parallel_env`` graph observation (a gymnasium ``GraphInstance``
    with one node per entity, agents first) of one world of ``agents`` agents.
    Vectorised: no loop over agents or edges."""
    nodes = np.asarray(graph.nodes, dtype=np.float32)
    edges = np.asarray(graph.edges, dtype=np.float32)
    links = np.asarray(graph.edge_links)
    if nodes.ndim != 2 or nodes.shape[1] != _core.NODE_DIM:
        raise ValueError(f"graph.nodes: expected shape (P, {_core.NODE_DIM}), got {nodes.shape}")
    if edges.ndim != 2 or edges.shape[1] != _core.EDGE_DIM or links.shape != (edges.shape[0], 2):
        raise ValueError(
            f"graph: expected edges (E, {_core.EDGE_DIM}) and edge_links (E, 2), got {edges.shape} and {links.shape}"
        )
    src, dst = links[:, 0].astype(np.int64), links[:, 1].astype(np.int64)
    if np.any((dst < 0) | (dst >= agents)) or np.any((src < 0) | (src >= nodes.shape[0])):
        raise ValueError("graph.edge_links: receivers must be agents (nodes 0..N-1) and senders nodes")
    if np.any(np.diff(dst) < 0):
        order = np.argsort(dst, kind="stable")
        src, dst, edges = src[order], dst[order], edges[order]
    offsets = np.zeros(agents + 1, dtype=np.uint32)
    np.cumsum(np.bincount(dst, minlength=agents), out=offsets[1:])
    return SimpleNamespace(
        worlds=1,
        agents=agents,
        offsets=offsets,
        src_agent=np.where(src < agents, src, NOT_AGENT).astype(np.uint32),
        src_type=np.argmax(nodes[src, 6:9], axis=1).astype(np.uint8),
        feat=np.ascontiguousarray(edges[:, :6]),
        dist=np.ascontiguousarray(edges[:, 6]),
    )


class Policy:
    """A trained policy: the checkpoint's actor acting greedily (argmax of
    the logits, first maximum: the rule of ``trainer eval``), with the GRU
    state kept per agent.

    Batched use with :class:`informarl.VecEnv`::

        env = informarl.VecEnv("target", 3, worlds=K, obs_mode="local", graph=True)
        obs, info = env.reset(seed=0)
        policy.reset()
        starts = None
        while ...:
            actions = policy.act(obs, info["graph"], starts)
            obs, rewards, terminated, truncated, info = env.step(actions)
            starts = truncated            # those worlds start an episode next

    ``starts`` (bool ``[K]``) zeroes the state of the worlds starting an
    episode; the first call after loading or :meth:`reset` starts every world.
    """

    def __init__(self, core: _core.Policy):
        self._core = core

    def act(self, obs: np.ndarray, graph: Any = None, starts: np.ndarray | None = None) -> np.ndarray:
        """Greedy actions uint8 ``[K, N]`` from ``obs`` float32 ``[K, N, obs_dim]``,
        the step's ``Graph`` (InforMARL policies) and ``starts`` bool ``[K]``."""
        return self._core.act(obs, graph, starts)

    def act_parallel(self, observations: dict) -> dict:
        """Greedy actions ``{agent: int}`` from one ``parallel_env`` step's
        observations (all agents). Call :meth:`reset` after each ``env.reset()``."""
        agents = sorted(observations, key=lambda a: int(str(a).rsplit("_", 1)[-1]))
        first = observations[agents[0]]
        if isinstance(first, dict):
            if self.obs_mode != "graph":
                raise ValueError(f"this policy reads {self.obs_mode!r} observations; create parallel_env(obs_mode={self.obs_mode!r})")
            obs = np.stack([observations[a]["obs"] for a in agents])[None].astype(np.float32, copy=False)
            graph = graph_from_instance(first["graph"], len(agents))
        else:
            if self.obs_mode == "graph":
                raise ValueError("this InforMARL policy reads the graph: create parallel_env(obs_mode='graph')")
            obs = np.stack([observations[a] for a in agents])[None].astype(np.float32, copy=False)
            graph = None
        actions = self._core.act(obs, graph, None)[0]
        return {a: int(actions[i]) for i, a in enumerate(agents)}

    def forward(self, obs: np.ndarray, graph: Any = None, h: np.ndarray | None = None, starts: np.ndarray | None = None):
        """One step without touching the policy's state: ``(logits [K, N, 5],
        h_next [K, N, H])`` from the state ``h`` ``[K, N, H]`` (zeros if None),
        zeroed first in the worlds flagged in ``starts``."""
        return self._core.forward(obs, graph, h, starts)

    def reset(self) -> None:
        """Forgets the recurrent state: the next call starts every world's episode."""
        self._core.reset()

    @property
    def logits(self) -> np.ndarray | None:
        """Logits float32 ``[K, N, 5]`` of the last :meth:`act`."""
        return self._core.logits

    @property
    def state(self) -> np.ndarray | None:
        """Recurrent state float32 ``[K, N, H]`` after the last :meth:`act`."""
        return self._core.state

    @property
    def obs_mode(self) -> str:
        """``"graph"`` (InforMARL: local observation + graph) or the flat mode of an RMAPPO baseline."""
        return self._core.obs_mode

    @property
    def obs_dim(self) -> int:
        """Width of one agent's observation the actor reads."""
        return self._core.obs_dim

    @property
    def state_dim(self) -> int:
        """Width H of each agent's recurrent state (0 if not recurrent)."""
        return self._core.state_dim

    @property
    def env_config(self) -> dict:
        """The worlds the policy was trained in (task, agents, obstacles_min, ...)."""
        return self._core.env_config

    @property
    def model_config(self) -> dict:
        """The architecture (``policy::ModelConfig``: gnn_layers, gnn_hidden, heads, ...)."""
        return self._core.model_config

    @property
    def path(self) -> str:
        """The checkpoint read."""
        return self._core.path

    def parameters(self) -> dict:
        """The actor's weights: ``{"actor.<name>": float32 array}`` as stored in the checkpoint."""
        return self._core.parameters()

    def __repr__(self) -> str:
        return repr(self._core)


def load_policy(path: str | os.PathLike) -> Policy:
    """Reads a trainer checkpoint (a ``.safetensors`` file, or a run folder:
    its newest usable checkpoint) and returns its :class:`Policy`.

    Raises ``FileNotFoundError`` for a missing path and ``ValueError`` naming
    the problem for a truncated, corrupt (checksum) or foreign file."""
    return Policy(_core.load_policy(os.fspath(path)))
