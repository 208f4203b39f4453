"""Gemma with mixture-of-experts attention, in openpi's parameter tree (`PaliGemma/llm/...`).

Letters: B batch, T query tokens, S key tokens, D width, N query heads, K key/value heads,
G = N / K query heads per KV head, H head dim, F MLP hidden, L layers, V vocabulary.

    llm = Gemma((get_config("gemma_2b"), get_config("gemma_300m")), adarms=(False, False))
    (out_prefix, out_suffix), kv = llm.apply(p, [x_prefix, x_suffix], positions_BT, mask_BTS)

Several experts share one attention: each expert has its own projections, norms and MLP (the second
expert's parameters carry the suffix `_1`, as openpi's π0 / π0.5 trees), and the queries / keys /
values of all experts are joined along the sequence before a single attention. Expert 0 is the
PaliGemma LLM (it owns the token embedder); expert 1 is an action expert. An expert whose input is
None is skipped (prefix-only and suffix-only passes).

Per layer (pre-norm, `nn.scan`-stacked: every layer parameter has a leading L axis):

    h = RMSNorm(x)                         fp32 statistics; adaRMS (scale, shift, gate from a condition) optional
    x = x + gate * Attn(h)                 RoPE (max wavelength 1e4), q * H^-0.5, GQA, fp32 logits/softmax
    h = RMSNorm(x);  x = x + gate * W_out(gelu_tanh(W_gate h) * W_up h)

KV cache: `kv = (k, v)`, each (L, B, S, K, H), RoPE already applied; a call with a cache appends its
own keys/values after the cached ones (shapes are static per call, so a Python loop over MINT's
scales traces one program). Checked against openpi's outputs (`fixtures/openpi_pi05_tiny`:
prefix/llm_out, prefix/kv_cache_*, joint/*, cached/*) in `tests/test_gemma.py`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

from mint_jax.errors import ConfigError
from mint_jax.models.layer_stack import scan_unroll
from mint_jax.models.remat import remat_layer
from mint_jax.sharding import constrain

Dtype = Any
PALIGEMMA_VOCAB_SIZE = 257_152
_BIG_NEG = -2.3819763e38  # openpi's masked-logit value (finite, so fully masked rows stay NaN-free)


@dataclasses.dataclass(frozen=True)
class GemmaConfig:
    width: int
    depth: int
    mlp_dim: int
    num_heads: int
    num_kv_heads: int
    head_dim: int

    def __post_init__(self):
        if self.num_heads % self.num_kv_heads:
            raise ConfigError(
                f"Gemma num_heads {self.num_heads} must be a multiple of num_kv_heads {self.num_kv_heads}"
            )

    def num_params(self, vocab_size: int = 0, adarms: bool = False) -> int:
        d, h = self.width, self.head_dim
        attn = self.num_heads * d * h * 2 + 2 * self.num_kv_heads * d * h
        norm = 2 * (d * 3 * d + 3 * d if adarms else d)
        per_layer = attn + 3 * d * self.mlp_dim + norm
        final = d * 3 * d + 3 * d if adarms else d
        return self.depth * per_layer + final + vocab_size * d


VARIANTS = {
    # openpi's `dummy` (the tiny fixture's both experts)
    "dummy": GemmaConfig(width=64, depth=4, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16),
    # π0 / π0.5 action expert (~300M with adaRMS; 311M as π0's)
    "gemma_300m": GemmaConfig(width=1024, depth=18, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=256),
    # PaliGemma's LLM (2.5B with the 257K-token embedder)
    "gemma_2b": GemmaConfig(width=2048, depth=18, mlp_dim=16_384, num_heads=8, num_kv_heads=1, head_dim=256),
}


def get_config(variant: str) -> GemmaConfig:
    if variant not in VARIANTS:
        raise ConfigError(f"unknown Gemma variant {variant!r}; known: {sorted(VARIANTS)}")
    return VARIANTS[variant]


def _name(base: str, i: int) -> str:
    return base if i == 0 else f"{base}_{i}"


def apply_rope(x_BTNH, positions_BT, max_wavelength: float = 10_000.0):
    """Rotary embedding on the two halves of the head dim, computed in fp32."""
    h = x_BTNH.shape[-1]
    timescale = max_wavelength ** (2 * jnp.arange(h // 2, dtype=jnp.float32) / h)
    rad = positions_BT[..., None, None].astype(jnp.float32) / timescale  # (B, T, 1, H/2)
    sin, cos = jnp.sin(rad), jnp.cos(rad)
    x1, x2 = jnp.split(x_BTNH.astype(jnp.float32), 2, axis=-1)
    return jnp.concatenate([x1 * cos - x2 * sin, x2 * cos + x1 * sin], axis=-1).astype(x_BTNH.dtype)


class RMSNorm(nn.Module):
    """x / rms(x) * (1 + scale); with a condition (adaRMS, π0.5's expert) `Dense_0(cond)` gives
    (scale, shift, gate) instead and the gate is returned for the residual."""

    @nn.compact
    def __call__(self, x_BTD, cond_BC=None):
        dtype = x_BTD.dtype
        xf = x_BTD.astype(jnp.float32)
        normed = xf * jax.lax.rsqrt(jnp.mean(jnp.square(xf), axis=-1, keepdims=True) + 1e-6)
        d = x_BTD.shape[-1]
        if cond_BC is None:
            scale = self.param("scale", nn.initializers.zeros, (d,), jnp.float32)
            return (normed * (1 + scale)).astype(dtype), None
        mod = nn.Dense(3 * d, kernel_init=nn.initializers.zeros, dtype=dtype, name="Dense_0")(cond_BC)
        scale, shift, gate = jnp.split(mod[:, None, :].astype(jnp.float32), 3, axis=-1)
        return (normed * (1 + scale) + shift).astype(dtype), gate.astype(dtype)


class Embedder(nn.Module):
    vocab_size: int
    width: int

    def setup(self):
        self.input_embedding = self.param(
            "input_embedding", nn.initializers.normal(), (self.vocab_size, self.width), jnp.float32
        )

    def encode(self, tokens_BT, dtype):
        x = jnp.take(self.input_embedding, tokens_BT, axis=0).astype(dtype)
        return x * jnp.sqrt(jnp.asarray(self.width, jnp.float32)).astype(dtype)

    def decode(self, x_BTD):
        return jnp.einsum(
            "BTD,VD->BTV", x_BTD, self.input_embedding.astype(x_BTD.dtype), preferred_element_type=jnp.float32
        )


def _w(module: nn.Module, name: str, shape, init):
    return module.param(name, init, shape, jnp.float32)


class _Einsum(nn.Module):
    """One projection weight `w`; LeCun-normal init with the fan-in over `in_axis` and leading
    per-head axes treated as a batch (as Gemma's q / kv / attn_vec initialisers)."""

    shape: tuple[int, ...]
    in_axis: int | tuple[int, ...] = -2
    batch_axis: tuple[int, ...] = ()

    @nn.compact
    def __call__(self, eqn: str, x):
        init = nn.initializers.lecun_normal(in_axis=self.in_axis, out_axis=-1, batch_axis=self.batch_axis)
        w = self.param("w", init, self.shape, jnp.float32)
        return jnp.einsum(eqn, x, w.astype(x.dtype))


ATTENTION_IMPLS = ("einsum", "xla", "cudnn")


FUSED_PAD = 8  # sequence lengths padded to a multiple of this for the fused kernels (cuDNN's backward with a mask
# wants even lengths: "Unsupported sequence length Q 567, KV 567" for 2 cameras + a 48-token prompt + 7 actions)


def _fused_attention(q, k, v, mask_BTS, impl: str):
    """`jax.nn.dot_product_attention` over (B, T, N, H) queries and (B, S, K, H) keys / values, T and S padded to a
    multiple of `FUSED_PAD`: padded keys are masked out, padded queries see key 0 only (no fully masked row) and are
    dropped from the output, so the result equals the unpadded attention."""
    t, s = q.shape[1], k.shape[1]
    pt, ps = -t % FUSED_PAD, -s % FUSED_PAD
    if pt or ps:
        q = jnp.pad(q, ((0, 0), (0, pt), (0, 0), (0, 0)))
        k, v = (jnp.pad(a, ((0, 0), (0, ps), (0, 0), (0, 0))) for a in (k, v))
        pad_rows = jnp.zeros((mask_BTS.shape[0], pt, s + ps), bool).at[:, :, 0].set(True)
        mask_BTS = jnp.concatenate([jnp.pad(mask_BTS, ((0, 0), (0, 0), (0, ps))), pad_rows], axis=1)
    enc = jax.nn.dot_product_attention(q, k, v, mask=mask_BTS[:, None], scale=1.0, implementation=impl)
    return enc[:, :t]


class Attention(nn.Module):
    """impl: 'einsum' (openpi's computation: fp32 logits, masked by a finite minimum), 'xla' or 'cudnn'
    (`jax.nn.dot_product_attention`, the latter cuDNN's fused kernel: NVIDIA GPUs, head dim <= 256 on Hopper)."""

    configs: tuple[GemmaConfig, ...]
    impl: str = "einsum"

    @nn.compact
    def __call__(self, xs, positions_BT, mask_BTS, kv_cache):
        c0 = self.configs[0]
        n, kh, h = c0.num_heads, c0.num_kv_heads, c0.head_dim
        for c in self.configs[1:]:
            if (c.num_heads, c.num_kv_heads, c.head_dim) != (n, kh, h):
                raise ConfigError(f"experts sharing one attention need equal heads/kv heads/head dim: {self.configs}")
        qs, ks, vs = [], [], []
        for i, (x, c) in enumerate(zip(xs, self.configs)):
            if x is None:
                continue
            if n == kh:
                q, k, v = _Einsum((3, n, c.width, h), batch_axis=(0, 1), name=_name("qkv_einsum", i))(
                    "BTD,SNDH->SBTNH", x
                )
            else:
                q = _Einsum((n, c.width, h), batch_axis=(0,), name=_name("q_einsum", i))("BTD,NDH->BTNH", x)
                k, v = _Einsum((2, kh, c.width, h), batch_axis=(0, 1), name=_name("kv_einsum", i))("BSD,CKDH->CBSKH", x)
            qs.append(q), ks.append(k), vs.append(v)
        q, k, v = (jnp.concatenate(a, axis=1) for a in (qs, ks, vs))
        dtype = q.dtype
        q = apply_rope(q, positions_BT) * jnp.asarray(h**-0.5, dtype)
        k = apply_rope(k, positions_BT)
        if kv_cache is not None:
            k = jnp.concatenate([kv_cache[0].astype(dtype), k], axis=1)
            v = jnp.concatenate([kv_cache[1].astype(dtype), v], axis=1)
        b, t = q.shape[:2]
        if mask_BTS.shape != (b, t, k.shape[1]):
            raise ConfigError(
                f"attention mask has shape {mask_BTS.shape}, expected (B, T, S) = "
                f"{(b, t, k.shape[1])} (S = cached + new keys)"
            )
        if self.impl == "einsum":
            q = q.reshape(b, t, kh, n // kh, h)
            logits = jnp.einsum("BTKGH,BSKH->BKGTS", q, k, preferred_element_type=jnp.float32)
            logits = jnp.where(mask_BTS[:, None, None, :, :], logits, _BIG_NEG)
            probs = jax.nn.softmax(logits, axis=-1).astype(dtype)
            enc = jnp.einsum("BKGTS,BSKH->BTKGH", probs, v).reshape(b, t, n, h)
        else:  # jax's fused attention (GQA by head groups; q is already scaled)
            enc = _fused_attention(q, k, v, mask_BTS, self.impl).astype(dtype)
        outs, start = [], 0
        for i, (x, c) in enumerate(zip(xs, self.configs)):
            if x is None:
                outs.append(None)
                continue
            end = start + x.shape[1]
            outs.append(
                _Einsum((n, h, c.width), in_axis=(0, 1), name=_name("attn_vec_einsum", i))(
                    "BTNH,NHD->BTD", enc[:, start:end]
                )
            )
            start = end
        return outs, (k, v)


class FeedForward(nn.Module):
    width: int
    hidden: int

    @nn.compact
    def __call__(self, x_BTD):
        init = nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))
        w_gate = self.param("gating_einsum", init, (2, self.width, self.hidden), jnp.float32).astype(x_BTD.dtype)
        w_out = self.param("linear", nn.initializers.lecun_normal(), (self.hidden, self.width), jnp.float32).astype(
            x_BTD.dtype
        )
        gate = nn.gelu(jnp.einsum("BTD,DF->BTF", x_BTD, w_gate[0]))  # tanh approximation, as Gemma
        return jnp.einsum("BTF,FD->BTD", gate * jnp.einsum("BTD,DF->BTF", x_BTD, w_gate[1]), w_out)


def _residual(x, y, gate):
    return x + y if gate is None else x + y * gate


class Block(nn.Module):
    configs: tuple[GemmaConfig, ...]
    dropout: float = 0.0
    deterministic: bool = True
    attention: str = "einsum"

    @nn.compact
    def __call__(self, xs, kv_cache, positions_BT, mask_BTS, conds):
        drop = nn.Dropout(self.dropout, broadcast_dims=(1,), deterministic=self.deterministic)
        # the residual stream: batch over (data, fsdp), the rest whole (a no-op outside `sharding.use_mesh`)
        xs = [None if x is None else constrain(x, ("batch", "seq", "embed")) for x in xs]
        normed, gates = [], []
        for i, x in enumerate(xs):
            y, g = (None, None) if x is None else RMSNorm(name=_name("pre_attention_norm", i))(x, conds[i])
            normed.append(y), gates.append(g)
        ys, kv = Attention(self.configs, self.attention, name="attn")(normed, positions_BT, mask_BTS, kv_cache)
        xs = [None if x is None else _residual(x, drop(y), g) for x, y, g in zip(xs, ys, gates)]
        out = []
        for i, (x, c) in enumerate(zip(xs, self.configs)):
            if x is None:
                out.append(None)
                continue
            y, g = RMSNorm(name=_name("pre_ffw_norm", i))(x, conds[i])
            y = FeedForward(c.width, c.mlp_dim, name=_name("mlp", i))(y)
            out.append(_residual(x, drop(y), g))
        return out, kv


class Gemma(nn.Module):
    """The mixture-of-experts Gemma. `configs[i]` is expert i; `adarms[i]` gives expert i adaRMS norms
    (π0.5's action expert) driven by `conds[i]` (B, width_i)."""

    configs: tuple[GemmaConfig, ...]
    adarms: tuple[bool, ...] | None = None
    vocab_size: int = PALIGEMMA_VOCAB_SIZE
    dtype: Dtype = jnp.bfloat16
    remat: str = "nothing_saveable"
    dropout: float = 0.0
    deterministic: bool = True  # False (with dropout > 0) in training; needs a 'dropout' rng
    unroll: int = 1  # layers per iteration of the layer loop (`depth`: no loop; same parameters either way)
    attention: str = "einsum"  # `ATTENTION_IMPLS`

    def setup(self):
        if self.attention not in ATTENTION_IMPLS:
            raise ConfigError(f"Gemma attention must be one of {ATTENTION_IMPLS}, got {self.attention!r}")
        adarms = self.adarms or (False,) * len(self.configs)
        if len(adarms) != len(self.configs):
            raise ConfigError(f"adarms has {len(adarms)} entries for {len(self.configs)} experts")
        self.embedder = Embedder(self.vocab_size, self.configs[0].width)
        block = remat_layer(Block, self.remat, "Gemma")
        self.layers = nn.scan(
            block,
            variable_axes={"params": 0},
            split_rngs={"params": True, "dropout": True},
            in_axes=(0, nn.broadcast, nn.broadcast, nn.broadcast),
            length=self.configs[0].depth,
            unroll=scan_unroll(self.unroll, self.configs[0].depth),
        )(self.configs, self.dropout, self.deterministic, self.attention)
        self.final_norms = [RMSNorm(name=_name("final_norm", i)) for i in range(len(self.configs))]
        for c in self.configs[1:]:
            if c.depth != self.configs[0].depth:
                raise ConfigError(f"experts sharing attention need equal depth: {self.configs}")

    def embed(self, tokens_BT):
        """Token ids -> embeddings (B, T, D_0) * sqrt(D_0), in the compute dtype."""
        return self.embedder.encode(tokens_BT, self.dtype)

    def logits(self, x_BTD):
        return self.embedder.decode(x_BTD)

    def __call__(self, xs: Sequence, positions_BT, mask_BTS, conds: Sequence | None = None, kv_cache=None):
        """xs[i]: expert i's inputs (B, T_i, D_i) or None. positions (B, sum T_i), mask (B, sum T_i, S) bool.
        Returns ([out_i (B, T_i, D_i) or None], kv_cache (k, v) each (L, B, S, K, H))."""
        if len(xs) != len(self.configs):
            raise ConfigError(f"Gemma got {len(xs)} inputs for {len(self.configs)} experts")
        conds = list(conds) if conds is not None else [None] * len(xs)
        adarms = self.adarms or (False,) * len(self.configs)
        for i, (a, c) in enumerate(zip(adarms, conds)):
            if xs[i] is not None and a != (c is not None):
                raise ConfigError(f"expert {i}: adarms={a} but its condition is {'missing' if a else 'given'}")
        xs = [None if x is None else x.astype(self.dtype) for x in xs]
        conds = [None if c is None else c.astype(self.dtype) for c in conds]
        xs, kv = self.layers(xs, kv_cache, positions_BT, mask_BTS, conds)
        outs = [None if x is None else f(x, c)[0] for f, x, c in zip(self.final_norms, xs, conds)]
        return outs, kv
