"""Scale-by-scale generation with a KV cache, fully inside `jit`; intent injection by forced tokens.

Letters: B batch, N best-of-N candidates, C context tokens, K scales, n_k tokens of scale k,
D width, V codebook, Z code dim, H horizon, A action dim.

    out = generate(policy, sdat, params, obs, rng, sampling=SamplingConfig(), forced=None)

1. context -> its keys/values, written once (the cache's prefix; `policy/transformer.py`), plus
   empty slots for the sum n_k action tokens;
2. for k = 1..K (a Python loop over the static scale list, unrolled at trace time: one transformer
   forward per scale, no per-token loop): inputs of scale k -> logits -> tokens (sampled, or the
   forced ones) -> f_hat_k = f_hat_{k-1} + lift_k(E[idx_k]) -> the input of scale k+1;
3. f_hat_K -> SDAT decoder -> actions (B, H, A).

`forced`: a list of up to K int32 arrays (B, n_k) for a prefix of the scales (intent injection:
`[idx_1_demo]`); entries < 0 are generated normally, so one batch can mix injected and free
examples. The scale-k forward still runs for forced scales: its keys/values are what later scales
attend to (REFERENCE-policy §5.10).

Best-of-N (`SamplingConfig.best_of` = N > 1): the context is prefilled once for the batch, the cache is
repeated N times, N candidates are decoded with different keys, and the most confident chunk
(`sampling.confidence`) of each example is kept.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from flax import linen as nn

from mint_jax.errors import ConfigError
from mint_jax.models import layer_stack
from mint_jax.policy import sampling as smp
from mint_jax.tokenizer.api import raw_to_actions
from mint_jax.tokenizer.model import SDAT


@dataclasses.dataclass(frozen=True)
class SamplingConfig:
    """method: 'greedy' | 'temperature' | 'top_k' | 'top_p' | 'top_k_top_p' (`sampling.METHODS`).
    Defaults are MINT-Light's: top-k 3, temperature 1. `best_of` candidates per example."""

    method: str = "top_k"
    temperature: float = 1.0
    top_k: int = 3
    top_p: float = 0.9
    best_of: int = 1

    def __post_init__(self):
        if self.method not in smp.METHODS:
            raise ConfigError(f"sampling method must be one of {smp.METHODS}, got {self.method!r}")
        if self.best_of < 1 or self.top_k < 1 or not self.temperature > 0:
            raise ConfigError(
                f"best_of {self.best_of} and top_k {self.top_k} must be >= 1, temperature {self.temperature} > 0"
            )

    @staticmethod
    def for_policy(backbone: str, method: str | None = None) -> SamplingConfig:
        """`method`, or the released policies' default: greedy for MINT-4B (a PaliGemma backbone), MINT-Light's
        top-k 3 otherwise (REFERENCE-policy.md)."""
        if method is None:
            method = "greedy" if backbone == "paligemma" else "top_k"
        return SamplingConfig(method=method)


GREEDY = SamplingConfig(method="greedy")


def _check_forced(forced, scales, batch):
    if forced is None:
        return []
    forced = list(forced)
    if len(forced) > len(scales):
        raise ConfigError(f"forced tokens for {len(forced)} scales; the policy has {len(scales)}")
    for k, f in enumerate(forced):
        if tuple(f.shape) != (batch, scales[k]):
            raise ConfigError(
                f"forced tokens of scale {k + 1} have shape {tuple(f.shape)}, expected ({batch}, {scales[k]})"
            )
    return [jnp.asarray(f, jnp.int32) for f in forced]


def _repeat(tree, n: int):
    return jax.tree.map(lambda x: jnp.repeat(x, n, axis=0), tree)


def decode_scales(policy: nn.Module, sdat: SDAT, params, ctx, rng, sampling: SamplingConfig, forced):
    """Steps 2-3 above from a prefilled context `ctx = (valid_BC, cond_BD, cache)`."""
    cfg, m = policy.cfg, type(policy)  # MintPolicy or Mint4BPolicy: the same method names
    valid_BC, cond_BD, cache = ctx
    pp, tp = {"params": layer_stack.restack(params["policy"])}, {"params": params["tokenizer"]}
    x = policy.apply(pp, cond_BD, method=m.start_inputs)
    fhat, idx_list, logits_list, z_list, hid1 = 0.0, [], [], [], None
    keys = jax.random.split(rng, cfg.num_scales)
    for k in range(cfg.num_scales):
        x = policy.apply(pp, k, x, method=m.embed_scale)
        logits, h, cache = policy.apply(pp, k, x, valid_BC, cond_BD, cache, method=m.decode_scale)
        idx = smp.sample_tokens(
            logits,
            keys[k],
            method=sampling.method,
            temperature=sampling.temperature,
            top_k=sampling.top_k,
            top_p=sampling.top_p,
        )
        if k < len(forced):
            idx = jnp.where(forced[k] >= 0, forced[k], idx)
        if k == 0:
            hid1 = h
        fhat = sdat.apply(tp, k, fhat, idx, method=SDAT.accumulate)
        if k + 1 < cfg.num_scales:
            z = sdat.apply(tp, k, fhat, method=SDAT.scale_input)
            z_list.append(z)
            x = policy.apply(pp, z, method=m.code_inputs)
        idx_list.append(idx)
        logits_list.append(logits)
    raw = sdat.apply(tp, fhat, method=SDAT.decode_latent)
    if cfg.intent == "codebook":
        intent = sdat.apply(tp, idx_list[0], method=SDAT.codebook_vectors).mean(axis=1)
    else:
        intent = hid1.mean(axis=1)
    b = valid_BC.shape[0]
    next_inputs = jnp.concatenate(z_list, axis=1) if z_list else jnp.zeros((b, 0, sdat.cfg.code_dim))
    return {
        "idx": idx_list,
        "logits": logits_list,
        "confidence": smp.confidence(logits_list),
        "next_inputs": next_inputs,
        "intent": intent.astype(jnp.float32),
        "fhat": fhat,
        "raw": raw,
        "actions": raw_to_actions(sdat.cfg, raw),
    }


def prefill_context(policy: nn.Module, params, obs):
    """Encode the observation and write its keys/values: -> (valid_BC, cond_BD, cache). `params` may hold
    per-layer weights (`models/layer_stack.split`), as every function here."""
    pp, m = {"params": layer_stack.restack(params["policy"])}, type(policy)
    ctx_BCD, valid_BC, cond_BD = policy.apply(pp, obs, method=m.encode_context)
    cache = policy.apply(pp, ctx_BCD, valid_BC, cond_BD, method=m.prefill)
    return valid_BC, cond_BD, cache


def generate(
    policy: nn.Module, sdat: SDAT, params, obs, rng, *, sampling: SamplingConfig = SamplingConfig(), forced=None
):
    """Observation -> dict(idx [K x (B, n_k)], logits [K x (B, n_k, V)], confidence (B,), intent (B, D|Z),
    next_inputs (B, n_2+..+n_K, Z) (the autoregressive inputs of scales 2..K), fhat (B, L', Z),
    raw (B, H, O), actions (B, H, A)). `params = {'policy': ..., 'tokenizer': ...}`.
    Jit it with `policy`, `sdat` and `sampling` static (`generate_fn` does)."""
    valid_BC, cond_BD, cache = prefill_context(policy, params, obs)
    b = valid_BC.shape[0]
    forced = _check_forced(forced, policy.cfg.scales, b)
    n = sampling.best_of
    if n == 1:
        return decode_scales(policy, sdat, params, (valid_BC, cond_BD, cache), rng, sampling, forced)
    # cache leaves are (L, B, ...) (MintPolicy: (L, B, N, S, H), MINT-4B: (L, B, S, K, H)): repeat along B;
    # the rest along their leading batch axis
    cache = jax.tree.map(lambda x: jnp.repeat(x, n, axis=1), cache)
    valid_BC, cond_BD, forced = _repeat((valid_BC, cond_BD, forced), n)
    out = decode_scales(policy, sdat, params, (valid_BC, cond_BD, cache), rng, sampling, forced)
    cand = jax.tree.map(lambda x: jnp.swapaxes(x.reshape((b, n) + x.shape[1:]), 0, 1), out)  # (N, B, ...)
    best, choice = smp.best_of_n(cand, cand["confidence"])
    best["best_of_index"] = choice
    return best


@functools.lru_cache(maxsize=16)
def generate_fn(policy: nn.Module, sdat: SDAT, sampling: SamplingConfig = SamplingConfig()):
    """Jitted `(params, obs, rng, forced) -> generate(...)` for one (policy, tokenizer, sampling)."""
    return jax.jit(
        lambda params, obs, rng, forced=None: generate(policy, sdat, params, obs, rng, sampling=sampling, forced=forced)
    )
