"""`paper` codebook mode: the codebook follows an EMA of its assigned queries (no gradient).

Per training step, over every scale k (one shared codebook) and the whole global batch:

    n_v   = sum_k #{queries of scale k assigned to code v}           (counts)
    s_v   = sum_k sum of those queries u_k (the NN-search inputs)     (sums, (V, C))
    N_v  <- gamma N_v + (1 - gamma) n_v        M_v <- gamma M_v + (1 - gamma) s_v
    Laplace smoothing:  N~_v = (N_v + eps) / (sum N + V eps) * sum N
    e_v  <- M_v / N~_v

State starts at N = 1, M = the initial codebook (each code "has seen itself once"), so a code that
is never assigned decays towards nothing in N and M alike and keeps its value, instead of the
0/eps blow-up of a zero-initialised state. Optional dead-code restart: codes with N below
`dead_code_threshold` are moved onto random queries of the batch (N reset to 1).

Statistics are summed across devices: under `jit` with globally sharded inputs the sums above are
global already; inside `shard_map`/`pmap` pass `axis_name` and they are `psum`-ed.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mint_jax.tokenizer.config import SDATConfig


def init_state(cfg: SDATConfig, codebook) -> dict:
    """{'cluster_size': (V,), 'embed_sum': (V, C)} for a codebook (V, C)."""
    # a copy: the state must not alias the params' codebook buffer (both are donated to the step)
    codebook = jnp.array(codebook, jnp.float32, copy=True)
    return {"cluster_size": jnp.ones((cfg.codebook_size,), jnp.float32), "embed_sum": codebook}


def batch_statistics(cfg: SDATConfig, out: dict, axis_name=None):
    """(counts (V,), sums (V, C)) of this step's assignments, over all scales."""
    counts = jnp.zeros((cfg.codebook_size,), jnp.float32)
    sums = jnp.zeros((cfg.codebook_size, cfg.code_dim), jnp.float32)
    for idx, u in zip(out["idx"], out["rest_down"]):
        onehot = jax.nn.one_hot(idx.reshape(-1), cfg.codebook_size, dtype=jnp.float32)  # (N, V)
        counts = counts + onehot.sum(0)
        sums = sums + jnp.matmul(
            onehot.T,
            jax.lax.stop_gradient(u).reshape(-1, cfg.code_dim).astype(jnp.float32),
            precision=jax.lax.Precision.HIGHEST,
        )
    if axis_name is not None:
        counts, sums = jax.lax.psum((counts, sums), axis_name)
    return counts, sums


def update(cfg: SDATConfig, state: dict, codebook, out: dict, rng=None, axis_name=None):
    """One EMA step -> (new codebook (V, C), new state). `out` is the SDAT forward output."""
    g, eps, v = cfg.ema_decay, cfg.ema_eps, cfg.codebook_size
    counts, sums = batch_statistics(cfg, out, axis_name)
    n = g * state["cluster_size"] + (1.0 - g) * counts
    m = g * state["embed_sum"] + (1.0 - g) * sums
    total = n.sum()
    smoothed = (n + eps) / (total + v * eps) * total
    new = m / smoothed[:, None]
    if cfg.dead_code_threshold > 0:
        if rng is None:
            raise ValueError("dead-code restart needs an rng")
        queries = jnp.concatenate([jax.lax.stop_gradient(u).reshape(-1, cfg.code_dim) for u in out["rest_down"]])
        pick = jax.random.randint(rng, (v,), 0, queries.shape[0])
        dead = n < cfg.dead_code_threshold
        new = jnp.where(dead[:, None], queries[pick].astype(jnp.float32), new)
        n = jnp.where(dead, 1.0, n)
        m = jnp.where(dead[:, None], new, m)
    del codebook  # the update is a function of the statistics only; kept for a uniform signature
    return new, {"cluster_size": n, "embed_sum": m}
