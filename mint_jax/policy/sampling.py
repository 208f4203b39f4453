"""Token sampling and chunk confidence for the next-scale policy.

Letters: B batch, L token positions (of one scale, or all scales concatenated), V codebook size,
K scales, N candidates of best-of-N.

Methods of `sample_tokens` (logits are tempered first, `logits / temperature`):

* `greedy`: argmax (MINT-4B default);
* `temperature`: a draw from softmax(logits / T);
* `top_k`: softmax over the k largest logits, one multinomial draw (MINT-Light: k=3, T=1); k=1 is
  greedy. Ties at the k-th value are all kept, as the reference's `logits < kth` filter does;
* `top_p`: nucleus: sort by probability, keep each token whose strictly-higher-probability mass is
  below p (so the token that crosses p is kept, the top token always), renormalise, draw;
* `top_k_top_p`: top-k, then the nucleus of what is left (MINT-4B's non-greedy path, p=0.9).

`top_p <= 0` disables the nucleus filter (reference behaviour).

Confidence of a chunk (§5.7): per position `1 - H(softmax(logits)) / log V` (1 for a one-hot
distribution, 0 for uniform), averaged over the positions of a scale, then over scales. Compute it
on the raw model logits.

`best_of_n` keeps, per chunk, the candidate with the highest confidence; `best_of_n_keys` draws N
candidates from one sampling function over N split RNG keys and keeps the best.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError

METHODS = ("greedy", "temperature", "top_k", "top_p", "top_k_top_p")


def top_k_filter(logits_LV, k: int):
    """-inf every logit below the k-th largest (ties at the k-th value are kept)."""
    v = logits_LV.shape[-1]
    if not 1 <= k <= v:
        raise ConfigError(f"top_k must be in 1..{v} (codebook size), got {k}")
    kth = jax.lax.top_k(logits_LV, k)[0][..., -1:]
    return jnp.where(logits_LV < kth, -jnp.inf, logits_LV)


def top_p_filter(logits_LV, p):
    """-inf every token outside the nucleus of mass p; p <= 0 keeps all tokens. `p` may be traced."""
    probs = jax.nn.softmax(logits_LV, axis=-1)
    order = jnp.argsort(-probs, axis=-1)  # descending probability
    sorted_p = jnp.take_along_axis(probs, order, axis=-1)
    higher_mass = jnp.cumsum(sorted_p, axis=-1) - sorted_p  # mass of strictly earlier tokens
    keep_sorted = higher_mass < p
    keep_sorted = keep_sorted.at[..., 0].set(True)
    inverse = jnp.argsort(order, axis=-1)
    keep = jnp.take_along_axis(keep_sorted, inverse, axis=-1)
    keep = keep | (jnp.asarray(p) <= 0)
    return jnp.where(keep, logits_LV, -jnp.inf)


@functools.partial(jax.jit, static_argnames=("method", "top_k"))
def sample_tokens(logits, rng=None, *, method: str = "greedy", temperature=1.0, top_k: int = 3, top_p=0.9):
    """(..., V) logits -> (...) int32 token ids. `method` and `top_k` are static; `temperature`
    (> 0) and `top_p` may be traced. `rng` (a JAX key) is unused, and may be None, for greedy and
    for top-k with k = 1."""
    if method not in METHODS:
        raise ConfigError(f"sampling method must be one of {METHODS}, got {method!r}")
    logits = jnp.asarray(logits, jnp.float32)
    if method == "greedy" or (method in ("top_k", "top_k_top_p") and top_k == 1):
        return jnp.argmax(logits, axis=-1).astype(jnp.int32)
    if rng is None:
        raise ConfigError(f"sampling method {method!r} needs an rng key")
    z = logits / temperature
    if method in ("top_k", "top_k_top_p"):
        z = top_k_filter(z, top_k)
    if method in ("top_p", "top_k_top_p"):
        z = top_p_filter(z, top_p)
    return jax.random.categorical(rng, z, axis=-1).astype(jnp.int32)


def token_confidence(logits_LV):
    """(..., V) -> (...): 1 - H(softmax(logits)) / log V per position."""
    logits_LV = jnp.asarray(logits_LV, jnp.float32)
    v = logits_LV.shape[-1]
    if v < 2:
        raise ConfigError(f"confidence needs a codebook of >= 2 entries, got V={v}")
    logp = jax.nn.log_softmax(logits_LV, axis=-1)
    p = jnp.exp(logp)
    entropy = -jnp.sum(jnp.where(p > 0, p * logp, 0.0), axis=-1)
    return 1.0 - entropy / np.log(v)


def scale_confidences(logits_LV, scales: Sequence[int]):
    """(..., L, V) logits of all scales concatenated (L = sum(scales)) -> (..., K) per-scale mean."""
    scales = tuple(int(n) for n in scales)
    if logits_LV.shape[-2] != sum(scales):
        raise ConfigError(f"logits have {logits_LV.shape[-2]} positions, scales {scales} need {sum(scales)}")
    conf_L = token_confidence(logits_LV)
    bounds = np.cumsum((0,) + scales)
    return jnp.stack([conf_L[..., a:b].mean(-1) for a, b in zip(bounds[:-1], bounds[1:])], axis=-1)


def confidence(logits_LV, scales: Sequence[int] | None = None):
    """Chunk confidence (...,): mean over positions of `token_confidence`; with `scales`, the mean
    over positions within each scale, then over scales (§5.7; this weights a 1-token scale like a
    4-token one). `logits_LV` may also be a list of per-scale (..., n_k, V) arrays."""
    if isinstance(logits_LV, (list, tuple)):
        return jnp.stack([token_confidence(x).mean(-1) for x in logits_LV], axis=-1).mean(-1)
    if scales is None:
        return token_confidence(logits_LV).mean(-1)
    return scale_confidences(logits_LV, scales).mean(-1)


def best_of_n(candidates, confidences_N):
    """Keep the most confident of N candidates of the same chunk.

    `candidates`: a pytree whose leaves have a leading N axis (tokens, actions, intents, ...), and
    then the batch axes of `confidences_N` ((N,) or (N, B...)); returns (chosen pytree without the
    N axis, index (B...) int32). Ties go to the lowest index.
    """
    conf = jnp.asarray(confidences_N)
    idx = jnp.argmax(conf, axis=0).astype(jnp.int32)

    def pick(leaf):
        leaf = jnp.asarray(leaf)
        if leaf.shape[: conf.ndim] != conf.shape:
            raise ConfigError(
                f"candidate leaf of shape {leaf.shape} does not start with the confidence shape {conf.shape}"
            )
        ix = idx.reshape((1,) + idx.shape + (1,) * (leaf.ndim - conf.ndim))
        return jnp.take_along_axis(leaf, ix, axis=0)[0]

    return jax.tree.map(pick, candidates), idx


def best_of_n_keys(sample_fn: Callable, rng, n: int):
    """Draw `n` candidates with `sample_fn(key) -> (candidate pytree, confidence)` over `n` split
    keys (vmapped) and keep the most confident: returns (candidate, confidence, index)."""
    if n < 1:
        raise ConfigError(f"best-of-N needs n >= 1, got {n}")
    keys = jax.random.split(rng, n)
    cands, confs = jax.vmap(sample_fn)(keys)
    best, idx = best_of_n((cands, confs), confs)
    return best[0], best[1], idx
