"""Load a trainer checkpoint into your own PyTorch module, then check it
against informarl's policy (the Rust actor) on a few episodes.

The module below names its parameters exactly like the checkpoint's
`actor.<name>` tensors (python/README.md), so loading is
`load_state_dict({name[len("actor."):]: tensor})` with `strict=True`. It runs
on the graph with one node per entity (`VecEnv.entity_graph()`, or the
`parallel_env` graph observation), the layout PyTorch Geometric uses; it
needs only torch (no PyTorch Geometric) and supports the default
architecture options (`edge_features`, `entity_state0`, `layer0_agg`).

    pip install torch safetensors
    python python/examples/torch_policy.py [--checkpoint PATH]
"""

import argparse
import json
import math
import pathlib

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file
from torch import nn

DEFAULT = pathlib.Path(__file__).resolve().parents[2] / "trainer" / "assets" / "target-n3-trained.safetensors"


def scatter_sum(src, index, size):
    out = src.new_zeros((size,) + src.shape[1:])
    return out.index_add_(0, index, src)


class EmbedConv(nn.Module):
    """Layer 0: per edge Linear, ReLU, LN, Linear, ReLU, LN; summed at the receiver."""

    def __init__(self, din, hid):
        super().__init__()
        self.lin1, self.norm1 = nn.Linear(din, hid), nn.LayerNorm(hid)
        self.lin2, self.norm2 = nn.Linear(hid, hid), nn.LayerNorm(hid)

    def forward(self, u):
        return self.norm2(torch.relu(self.lin2(self.norm1(torch.relu(self.lin1(u))))))


class UniMP(nn.Module):
    """TransformerConv: heads averaged, edge feature added to keys and values, skip connection, ReLU."""

    def __init__(self, hid, heads, de):
        super().__init__()
        self.hid, self.heads = hid, heads
        self.query, self.key, self.value = (nn.Linear(hid, heads * hid) for _ in range(3))
        self.skip = nn.Linear(hid, hid)
        self.edge = nn.Linear(de, heads * hid, bias=False)

    def forward(self, h, src, dst, ef):
        H, C, P = self.heads, self.hid, h.shape[0]
        e = self.edge(ef)
        q = self.query(h)[dst].view(-1, H, C)
        k = (self.key(h)[src] + e).view(-1, H, C)
        v = (self.value(h)[src] + e).view(-1, H, C)
        score = (q * k).sum(-1) / math.sqrt(C)  # [E, H]
        mx = torch.full((P, H), -torch.inf).scatter_reduce(0, dst[:, None].expand(-1, H), score, "amax")
        w = torch.exp(score - mx[dst])
        a = w / scatter_sum(w, dst, P)[dst]
        msg = scatter_sum(a[:, :, None] * v, dst, P).mean(dim=1)  # mean over heads
        return torch.relu(msg + self.skip(h))


class GRUWithNorm(nn.GRUCell):
    """PyTorch's GRUCell (gates r, z, n) followed by a LayerNorm of its output."""

    def __init__(self, hid):
        super().__init__(hid, hid)
        self.norm = nn.LayerNorm(hid)


class GNN(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        C, self.cfg = cfg["gnn_hidden"], cfg
        self.de = 1 if cfg["edge_features"] == "Distance" else 3
        self.type_embedding = nn.Parameter(torch.zeros(3, cfg["type_embed"]))
        self.embed = EmbedConv(6 + cfg["type_embed"] + self.de, C)
        if cfg["entity_state0"] == "PerType":
            self.entity_state0 = nn.Parameter(torch.zeros(2, C))
        for l in range(1, cfg["gnn_layers"] + 1):
            setattr(self, f"conv{l}", UniMP(C, cfg["heads"], self.de))

    def forward(self, x, edge_index, edge_attr):
        """h^L of every node [P, C] of a graph with one node per entity."""
        src, dst = edge_index
        P, C = x.shape[0], self.cfg["gnn_hidden"]
        feat, dist = edge_attr[:, :6], edge_attr[:, 6:7]
        ef = dist if self.de == 1 else torch.cat([feat[:, 2:4], dist], dim=1)
        src_type = x[src, 6:9].argmax(dim=1)
        u = torch.cat([feat, self.type_embedding[src_type], ef], dim=1)
        h = scatter_sum(self.embed(u), dst, P)
        deg = scatter_sum(torch.ones_like(dist[:, 0]), dst, P).clamp(min=1)[:, None]
        agg = self.cfg.get("layer0_agg", "Sum")
        if agg == "Mean":
            h = h / deg
        elif agg == "SqrtScaled":
            h = h / deg.sqrt()
        node_type = x[:, 6:9].argmax(dim=1)
        if self.cfg["entity_state0"] == "PerType":  # goals and obstacles start from a learned row
            rows = self.entity_state0[(node_type - 1).clamp(min=0)]
            h = torch.where((node_type > 0)[:, None], rows, h)
        for l in range(1, self.cfg["gnn_layers"] + 1):
            h = getattr(self, f"conv{l}")(h, src, dst, ef)
        return h


class Actor(nn.Module):
    """InforMARL's actor; parameter names = the checkpoint's `actor.<name>`."""

    def __init__(self, cfg):
        super().__init__()
        C, Hd = cfg["gnn_hidden"], cfg["hidden"]
        self.gnn = GNN(cfg)
        self.base = nn.Module()
        self.base.norm0, self.base.fc1 = nn.LayerNorm(6 + C), nn.Linear(6 + C, Hd)
        self.base.norm1, self.base.fc2, self.base.norm2 = nn.LayerNorm(Hd), nn.Linear(Hd, Hd), nn.LayerNorm(Hd)
        self.rnn = GRUWithNorm(Hd)
        self.head = nn.Linear(Hd, 5)

    def forward(self, x, edge_index, edge_attr, h):
        """Logits [A, 5] and the next state [A, H] of the graph's A agent nodes
        (in node order), from their state h [A, H]."""
        agents = x[:, 6] == 1
        xa = x[agents]
        obs = torch.cat([xa[:, 0:4], xa[:, 4:6] - xa[:, 2:4]], dim=1)  # [v, p, g - p]
        z = torch.cat([obs, self.gnn(x, edge_index, edge_attr)[agents]], dim=1)
        b = self.base
        z = b.norm2(torch.tanh(b.fc2(b.norm1(torch.tanh(b.fc1(b.norm0(z)))))))
        h = self.rnn(z, h)
        return self.head(self.rnn.norm(h)), h


def load_actor(path):
    with safe_open(str(path), "pt") as f:
        cfg = json.loads(f.metadata()["config"])
    if cfg["kind"] != "InforMarl":
        raise SystemExit(f"{path}: this example builds the InforMARL actor, the checkpoint holds {cfg['kind']}")
    actor = Actor(cfg)
    tensors = load_file(str(path))
    actor.load_state_dict({k[len("actor."):]: v for k, v in tensors.items() if k.startswith("actor.")}, strict=True)
    return actor.eval(), cfg


def main():
    import informarl

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(DEFAULT))
    ap.add_argument("--worlds", type=int, default=32)
    ap.add_argument("--steps", type=int, default=50)
    a = ap.parse_args()
    actor, cfg = load_actor(a.checkpoint)
    policy = informarl.load_policy(a.checkpoint)
    env_cfg = policy.env_config
    k, n = a.worlds, env_cfg["agents"]
    env = informarl.VecEnv(env_cfg["task"], n, worlds=k, obstacles=(env_cfg["obstacles_min"], env_cfg["obstacles_max"]), seed=3)
    obs, info = env.reset()
    h = torch.zeros(k * n, cfg["hidden"])
    starts, worst, same = None, 0.0, 0
    with torch.no_grad():
        for _ in range(a.steps):
            actions = policy.act(obs, info["graph"], starts)
            eg = env.entity_graph()
            if starts is not None:
                h = h.view(k, n, -1).masked_fill(torch.from_numpy(starts)[:, None, None], 0).view(k * n, -1)
            logits, h = actor(torch.from_numpy(eg["x"]), torch.from_numpy(eg["edge_index"]), torch.from_numpy(eg["edge_attr"]), h)
            worst = max(worst, float((logits.view(k, n, 5) - torch.from_numpy(policy.logits)).abs().max()))
            same += int((logits.argmax(dim=1).view(k, n).numpy() == actions).sum())
            obs, _, _, starts, info = env.step(actions)
    print(f"PyTorch actor vs informarl (Rust) over {a.steps} steps of {k} worlds: max |logit diff| {worst:.2e}, "
          f"same greedy action {same}/{a.steps * k * n}")


if __name__ == "__main__":
    main()
