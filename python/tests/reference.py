"""An independent NumPy (float64) implementation of the actor's forward pass,
written from python/README.md's description of the checkpoint layout and the
equations. The tests check it against the Rust actor behind ``load_policy``,
which checks the documentation as much as the bindings."""

from __future__ import annotations

import json

import numpy as np
from safetensors import safe_open

NOT_AGENT = 2**32 - 1
LN_EPS = 1e-5


def load(path):
    """(tensors {name: float64 array} of the actor, ModelConfig dict) of a checkpoint."""
    with safe_open(path, "np") as f:
        meta = f.metadata()
        tensors = {k[len("actor."):]: f.get_tensor(k).astype(np.float64) for k in f.keys() if k.startswith("actor.")}
    return tensors, json.loads(meta["config"])


def layer_norm(x, g, b):
    mu = x.mean(axis=-1, keepdims=True)
    var = ((x - mu) ** 2).mean(axis=-1, keepdims=True)
    return (x - mu) / np.sqrt(var + LN_EPS) * g + b


def relu(x):
    return np.maximum(x, 0.0)


def sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def linear(p, name, x, bias=True):
    y = x @ p[name + ".weight"].T
    return y + p[name + ".bias"] if bias else y


def gnn(p, cfg, recv, src_agent, src_type, feat, dist, receivers):
    """h^L of every receiving agent, [R, C]."""
    C, H = cfg["gnn_hidden"], cfg["heads"]
    if cfg["edge_features"] == "Distance":
        ef = dist[:, None]
    else:  # RelPosDistance
        ef = np.concatenate([feat[:, 2:4], dist[:, None]], axis=1)
    # Layer 0 (EmbedConv), per edge, then a sum at the receiver.
    u = np.concatenate([feat, p["gnn.type_embedding"][src_type], ef], axis=1)
    m = layer_norm(relu(linear(p, "gnn.embed.lin1", u)), p["gnn.embed.norm1.weight"], p["gnn.embed.norm1.bias"])
    m = layer_norm(relu(linear(p, "gnn.embed.lin2", m)), p["gnn.embed.norm2.weight"], p["gnn.embed.norm2.bias"])
    h = np.zeros((receivers, C))
    np.add.at(h, recv, m)
    deg = np.bincount(recv, minlength=receivers).astype(np.float64)
    agg = cfg.get("layer0_agg", "Sum")
    if agg == "Mean":
        h /= np.maximum(deg, 1.0)[:, None]
    elif agg == "SqrtScaled":
        h /= np.sqrt(np.maximum(deg, 1.0))[:, None]
    # Goals and obstacles: no incoming edges; rows [goal, obstacle].
    ht = p["gnn.entity_state0"] if cfg["entity_state0"] == "PerType" else np.zeros((2, C))
    is_agent = src_agent != NOT_AGENT
    for l in range(1, cfg["gnn_layers"] + 1):
        c = f"gnn.conv{l}"
        q = linear(p, c + ".query", h).reshape(-1, H, C)
        k_a, v_a = linear(p, c + ".key", h), linear(p, c + ".value", h)
        k_t, v_t = linear(p, c + ".key", ht), linear(p, c + ".value", ht)
        row = np.where(is_agent, src_agent, 0).astype(np.int64)
        trow = np.clip(src_type.astype(np.int64) - 1, 0, 1)
        k = np.where(is_agent[:, None], k_a[row], k_t[trow])
        v = np.where(is_agent[:, None], v_a[row], v_t[trow])
        e = linear(p, c + ".edge", ef, bias=False)
        k = (k + e).reshape(-1, H, C)
        v = (v + e).reshape(-1, H, C)
        score = (q[recv] * k).sum(-1) / np.sqrt(C)  # [E, H]
        a = np.zeros_like(score)
        for i in np.unique(recv):
            s = score[recv == i]
            w = np.exp(s - s.max(axis=0))
            a[recv == i] = w / w.sum(axis=0)
        msg = np.zeros((receivers, H, C))
        np.add.at(msg, recv, a[:, :, None] * v)
        h_new = relu(msg.mean(axis=1) + linear(p, c + ".skip", h))
        ht = relu(linear(p, c + ".skip", ht))
        h = h_new
    return h


def trunk(p, z, h):
    x = layer_norm(z, p["base.norm0.weight"], p["base.norm0.bias"])
    x = layer_norm(np.tanh(linear(p, "base.fc1", x)), p["base.norm1.weight"], p["base.norm1.bias"])
    x = layer_norm(np.tanh(linear(p, "base.fc2", x)), p["base.norm2.weight"], p["base.norm2.bias"])
    if "rnn.weight_ih" in p:
        Hd = p["rnn.weight_hh"].shape[1]
        gi = x @ p["rnn.weight_ih"].T + p["rnn.bias_ih"]
        gh = h @ p["rnn.weight_hh"].T + p["rnn.bias_hh"]
        r = sigmoid(gi[:, :Hd] + gh[:, :Hd])
        zg = sigmoid(gi[:, Hd : 2 * Hd] + gh[:, Hd : 2 * Hd])
        n = np.tanh(gi[:, 2 * Hd :] + r * gh[:, 2 * Hd :])
        h = (1.0 - zg) * n + zg * h
        x = layer_norm(h, p["rnn.norm.weight"], p["rnn.norm.bias"])
    return linear(p, "head", x), h


def actor_step(p, cfg, obs, graph, h):
    """One step of K worlds: obs [K, N, 6], a Graph (CSR), h [K, N, H] ->
    (logits [K, N, 5], h_next [K, N, H]) in float64."""
    K, N, _ = obs.shape
    R = K * N
    offsets = np.asarray(graph.offsets, dtype=np.int64)
    recv = np.repeat(np.arange(R), np.diff(offsets))
    xagg = gnn(
        p,
        cfg,
        recv,
        np.asarray(graph.src_agent, dtype=np.int64),
        np.asarray(graph.src_type, dtype=np.int64),
        np.asarray(graph.feat, dtype=np.float64),
        np.asarray(graph.dist, dtype=np.float64),
        R,
    )
    z = np.concatenate([obs.reshape(R, -1).astype(np.float64), xagg], axis=1)
    logits, h_next = trunk(p, z, h.reshape(R, -1).astype(np.float64))
    return logits.reshape(K, N, -1), h_next.reshape(K, N, -1)
