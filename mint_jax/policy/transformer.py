"""The policy transformer: pre-norm blocks with FiLM / AdaLN-Zero conditioning and a KV cache.

Einsum alphabet: B batch, T query tokens, S key tokens (the cache length when cached), N heads,
H head dim, D width, F MLP hidden, L layers.

One module serves the three ways the policy runs it (`mode`):

    'full'     x_BTD, mask_BTS (S = T), no cache                     training / reference
    'prefill'  the context x_BCD, mask_BCC; returns its keys/values as the cache's prefix
    'decode'   the n_k tokens of scale k, at action slot `pos` (static); keys = [context ; action
               slots < pos + n_k], mask_BTC covering the context keys only (scale k sees every
               earlier scale and itself: block-causal)

The cache (`init_action_cache` + prefill) is a dict of (L, B, heads, slots, head_dim) arrays,
layer-major because the layer stack is an `nn.scan`, head-major so the attention contractions read
it without a transpose: 'ctx_k'/'ctx_v' (C slots, written once by the prefill and only read after)
and 'act_k'/'act_v' (one slot per action token, sum n_k). A decode step reads the context part and
rewrites only the small action part, so its memory traffic is one read of the prefix per layer
(a single buffer of context + action slots would be copied whole through the scan at every step).

Conditioning (`cond_BD`, one vector per example, e.g. the pooled instruction):

    film   h = LN(x) * (1 + gamma) + beta          (gamma, beta) = Dense(cond), zero-initialised
    adaln  h = LN'(x) * (1 + scale) + shift,  x += gate * f(h)  (AdaLN-Zero: LN' without affine,
           modulation SiLU -> Dense(6D) zero-initialised, so every block starts as the identity)
    none   h = LN(x)

Attention logits, softmax and norm statistics are float32; matmuls run in `dtype`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

from mint_jax.models.layer_stack import scan_unroll

Dtype = Any
NEG_INF = -1e30  # finite: a fully masked row (padding) gives a uniform softmax, never NaN


def trunc_init(width: int):
    # MINT-Light: trunc-normal std sqrt(1 / (3 W)) for linear and embedding weights
    return nn.initializers.truncated_normal(stddev=(1.0 / (3.0 * width)) ** 0.5)


MODES = ("full", "prefill", "decode")


def _attend(q_BTNH, k_BNSH, v_BNSH, mask_BTS, scale, dtype):
    """-> (probs-weighted values (B, T, N, H), nothing cached). Logits and softmax in float32."""
    logits_BNTS = (
        jnp.einsum("BTNH,BNSH->BNTS", q_BTNH, k_BNSH.astype(dtype), preferred_element_type=jnp.float32) * scale
    )
    logits_BNTS = jnp.where(mask_BTS[:, None], logits_BNTS, NEG_INF)
    probs_BNTS = jax.nn.softmax(logits_BNTS, axis=-1).astype(dtype)
    return jnp.einsum("BNTS,BNSH->BTNH", probs_BNTS, v_BNSH.astype(dtype))


class Attention(nn.Module):
    num_heads: int
    head_dim: int
    width: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, mask_BTS, cache=None, pos: int = 0, mode: str = "full"):
        """-> (output (B, T, D), new cache slice: prefill {'ctx_k', 'ctx_v'}, decode {'act_k', 'act_v'},
        full None)."""
        init = trunc_init(self.width)
        n, h = self.num_heads, self.head_dim
        w_qkv = self.param("qkv_einsum", init, (3, self.width, n, h), jnp.float32)
        w_out = self.param("attn_vec_einsum", init, (n, h, self.width), jnp.float32)
        x = x_BTD.astype(self.dtype)
        q_BTNH, k_BNTH, v_BNTH = (
            jnp.einsum("BTD,DNH->BTNH", x, w_qkv[0].astype(self.dtype)),
            jnp.einsum("BTD,DNH->BNTH", x, w_qkv[1].astype(self.dtype)),
            jnp.einsum("BTD,DNH->BNTH", x, w_qkv[2].astype(self.dtype)),
        )
        scale = h**-0.5
        if mode != "decode":
            out_BTNH = _attend(q_BTNH, k_BNTH, v_BNTH, mask_BTS, scale, self.dtype)
            new_cache = None
            if mode == "prefill":
                new_cache = {"ctx_k": k_BNTH, "ctx_v": v_BNTH}  # in the compute dtype, as the action slots
        else:
            # this scale's keys/values into its action slots; then one softmax over [context ; slots < pos + T]
            t = x_BTD.shape[1]
            act_k = jax.lax.dynamic_update_slice_in_dim(cache["act_k"], k_BNTH.astype(cache["act_k"].dtype), pos, 2)
            act_v = jax.lax.dynamic_update_slice_in_dim(cache["act_v"], v_BNTH.astype(cache["act_v"].dtype), pos, 2)
            seen_k, seen_v = act_k[:, :, : pos + t], act_v[:, :, : pos + t]
            c = cache["ctx_k"].shape[2]
            logits_ctx = (
                jnp.einsum(
                    "BTNH,BNCH->BNTC", q_BTNH, cache["ctx_k"].astype(self.dtype), preferred_element_type=jnp.float32
                )
                * scale
            )
            logits_ctx = jnp.where(mask_BTS[:, None], logits_ctx, NEG_INF)
            logits_act = (
                jnp.einsum("BTNH,BNAH->BNTA", q_BTNH, seen_k.astype(self.dtype), preferred_element_type=jnp.float32)
                * scale
            )
            probs = jax.nn.softmax(jnp.concatenate([logits_ctx, logits_act], axis=-1), axis=-1).astype(self.dtype)
            out_BTNH = jnp.einsum("BNTC,BNCH->BTNH", probs[..., :c], cache["ctx_v"].astype(self.dtype)) + jnp.einsum(
                "BNTA,BNAH->BTNH", probs[..., c:], seen_v.astype(self.dtype)
            )
            new_cache = {"act_k": act_k, "act_v": act_v}
        return jnp.einsum("BTNH,NHD->BTD", out_BTNH, w_out.astype(self.dtype)), new_cache


class SwiGLU(nn.Module):
    width: int
    mlp_dim: int
    dropout: float = 0.0
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, train: bool = False):
        init = trunc_init(self.width)
        w_in = self.param("gating_einsum", init, (2, self.width, self.mlp_dim), jnp.float32)
        w_out = self.param("linear", init, (self.mlp_dim, self.width), jnp.float32)
        gate_BTF, up_BTF = jnp.einsum("BTD,XDF->XBTF", x_BTD.astype(self.dtype), w_in.astype(self.dtype))
        h_BTF = nn.silu(gate_BTF) * up_BTF
        if self.dropout > 0:
            h_BTF = nn.Dropout(self.dropout)(h_BTF, deterministic=not train)
        return jnp.einsum("BTF,FD->BTD", h_BTF, w_out.astype(self.dtype))


class Block(nn.Module):
    """One pre-norm block; returns (x, new cache slice). Scanned over layers by `Transformer`."""

    width: int
    num_heads: int
    head_dim: int
    mlp_dim: int
    conditioning: str = "film"
    dropout: float = 0.0
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, cond_BD, mask_BTS, cache, pos, mode: str = "full", train: bool = False):
        d = self.width
        affine = self.conditioning != "adaln"
        ln1 = nn.LayerNorm(
            epsilon=1e-6, use_bias=affine, use_scale=affine, dtype=jnp.float32, name="pre_attention_norm"
        )
        ln2 = nn.LayerNorm(epsilon=1e-6, use_bias=affine, use_scale=affine, dtype=jnp.float32, name="pre_ffw_norm")
        n_mod = {"film": 4, "adaln": 6, "none": 0}[self.conditioning]
        if n_mod:
            mod = nn.Dense(n_mod * d, kernel_init=nn.initializers.zeros, name="modulation")(
                nn.silu(cond_BD.astype(jnp.float32))
            )
            mod = jnp.split(mod[:, None, :], n_mod, axis=-1)  # each (B, 1, D)
        if self.conditioning == "adaln":
            shift1, scale1, gate1, shift2, scale2, gate2 = mod
        elif self.conditioning == "film":
            (scale1, shift1, scale2, shift2), gate1, gate2 = mod, 1.0, 1.0
        else:
            shift1 = scale1 = shift2 = scale2 = 0.0
            gate1 = gate2 = 1.0

        h = ln1(x_BTD.astype(jnp.float32)) * (1.0 + scale1) + shift1
        a, new_cache = Attention(self.num_heads, self.head_dim, d, self.dtype, name="attn")(
            h, mask_BTS, cache, pos, mode
        )
        if self.dropout > 0:
            a = nn.Dropout(self.dropout)(a, deterministic=not train)
        x_BTD = x_BTD + gate1 * a.astype(jnp.float32)
        h = ln2(x_BTD) * (1.0 + scale2) + shift2
        m = SwiGLU(d, self.mlp_dim, self.dropout, self.dtype, name="mlp")(h, train)
        x_BTD = x_BTD + gate2 * m.astype(jnp.float32)
        return x_BTD, new_cache


class _ScanBody(nn.Module):
    """`Block` in the (carry, xs) -> (carry, ys) form nn.scan wants: carry = x, xs = this layer's cache
    slice (decode: context and action parts), ys = its new part (prefill: context; decode: action)."""

    block: dict
    pos: int = 0
    mode: str = "full"
    train: bool = False

    @nn.compact
    def __call__(self, x_BTD, cache, cond_BD, mask_BTS):
        x_BTD, new_cache = Block(**self.block, name="block")(
            x_BTD, cond_BD, mask_BTS, cache, self.pos, self.mode, self.train
        )
        return x_BTD, new_cache


class Transformer(nn.Module):
    """L scanned blocks + final norm. Parameters: `layers/block/...` with a leading (L,) axis,
    `final_norm`."""

    width: int
    depth: int
    num_heads: int
    head_dim: int
    mlp_dim: int
    conditioning: str = "film"
    dropout: float = 0.0
    dtype: Dtype = jnp.float32
    unroll: int = 1  # layers per loop iteration (`depth`: no loop; same parameters)

    @nn.compact
    def __call__(self, x_BTD, cond_BD, mask_BTS, cache=None, pos: int = 0, mode: str = "full", train: bool = False):
        """Returns (hidden (B, T, D) float32 after the final norm, new cache: prefill -> {'ctx_k', 'ctx_v'};
        decode (`cache` the whole dict, `pos` the scale's first action slot) -> the dict with its action
        part rewritten; full -> None)."""
        if mode not in MODES:
            raise ValueError(f"Transformer mode must be one of {MODES}, got {mode!r}")
        if (cache is None) != (mode != "decode"):
            raise ValueError(f"Transformer mode {mode!r}: a cache is needed by (and only by) 'decode'")
        block = dict(
            width=self.width,
            num_heads=self.num_heads,
            head_dim=self.head_dim,
            mlp_dim=self.mlp_dim,
            conditioning=self.conditioning,
            dropout=self.dropout,
            dtype=self.dtype,
        )
        scan = nn.scan(
            _ScanBody,
            variable_axes={"params": 0},
            split_rngs={"params": True, "dropout": True},
            in_axes=(0, nn.broadcast, nn.broadcast),
            length=self.depth,
            unroll=scan_unroll(self.unroll, self.depth),
        )
        x_BTD, new_cache = scan(block=block, pos=int(pos), mode=mode, train=train, name="layers")(
            x_BTD.astype(jnp.float32), cache, cond_BD, mask_BTS
        )
        if mode == "decode":
            new_cache = {**cache, **new_cache}
        x_BTD = nn.LayerNorm(epsilon=1e-6, dtype=jnp.float32, name="final_norm")(x_BTD)
        return x_BTD, new_cache
