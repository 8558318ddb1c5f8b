"""InforMARL from Python: the Rust worlds and trained policies.

- :func:`parallel_env` -- the worlds as a PettingZoo ``ParallelEnv`` (one
  world; observation modes ``graph``, ``local``, ``global``, ``global-no-goals``, ``nbd``; the
  paper's metrics in ``infos`` at the end of an episode).
- :class:`VecEnv` -- K worlds stepped in Rust per call, NumPy arrays in and
  out (batched observations, the agent-entity graph in CSR form, rewards,
  done flags); ``VecEnv.shield(logits)`` passes a step's greedy actions
  through the contact shield (Target), as ``trainer eval --shield``.
- :func:`load_policy` -- a trainer checkpoint as a :class:`Policy` that acts
  greedily from a ``VecEnv`` step (or from ``parallel_env`` observations),
  keeping the GRU state per agent.
- :func:`trainer_eval` -- the reference evaluation, the code of
  ``trainer eval`` (``shield=True``: ``trainer eval --shield``).

The checkpoint layout (for loading the weights into your own PyTorch
module) is documented in ``python/README.md``.
"""

from ._core import (
    EDGE_DIM,
    EVAL_SEED_OFFSET,
    NODE_DIM,
    NOT_AGENT,
    NUM_ACTIONS,
    OBS_MODES,
    TASKS,
    Graph,
    VecEnv,
    __version__,
    trainer_eval,
)
from .env import InforMARLParallelEnv, parallel_env
from .policy import Policy, graph_from_instance, load_policy

__all__ = [
    "EDGE_DIM",
    "EVAL_SEED_OFFSET",
    "NODE_DIM",
    "NOT_AGENT",
    "NUM_ACTIONS",
    "OBS_MODES",
    "TASKS",
    "Graph",
    "InforMARLParallelEnv",
    "Policy",
    "VecEnv",
    "__version__",
    "graph_from_instance",
    "load_policy",
    "parallel_env",
    "trainer_eval",
]
