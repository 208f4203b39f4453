"""MINT's next-scale policy: context prefix + K scales of SDAT tokens through one transformer.

Letters: B batch, C context tokens, K scales, n_k tokens of scale k, L = sum(n_k) action tokens,
D width, V codebook size, Z code dim (SDAT latent channels).

Sequence = [context (C) ; scale 1 (n_1) ; ... ; scale K (n_K)], attention `masks.attention_mask`
(context = bidirectional prefix that never sees actions; scale k sees context + scales <= k).

Action-token inputs (before the transformer):

    scale 1:   start token(s): a learned vector ('learned', MINT-4B) or MLP(cond) ('cond', MINT-Light),
               repeated n_1 times
    scale k+1: Dense(Z -> D) of the SDAT input AREA_{n_{k+1}}(f_hat_k) (teacher forcing in training,
               built from the sampled tokens at inference: `policy/decode.py`)
    + level_embedding[k] (context gets level_embedding[0]) + action_position_embedding[position]

Head: LN -> Dense(D) -> SiLU -> Dense(V) logits per action token.

Parameters (plain nested dict): context/..., transformer/layers/block/... (leading depth axis),
transformer/final_norm, level_embedding (K+1, D), action_position_embedding (L, D), start_* ,
code_in_proj, head_norm, head_0, head_1.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import linen as nn

from mint_jax.policy import masks
from mint_jax.policy.config import PolicyConfig
from mint_jax.policy.context import ContextEncoder
from mint_jax.policy.mint4b import Mint4BPolicy
from mint_jax.policy.transformer import Transformer, trunc_init


def compute_dtype(cfg: PolicyConfig):
    return jnp.bfloat16 if cfg.dtype == "bfloat16" else jnp.float32


def init_action_cache(cfg: PolicyConfig, batch: int):
    """The empty action part of the KV cache: {'act_k', 'act_v'}, each (depth, B, heads, sum n_k, head_dim)
    in the compute dtype; the prefill adds the context part."""
    shape = (cfg.depth, batch, cfg.num_heads, cfg.num_action_tokens, cfg.head_dim)
    z = jnp.zeros(shape, compute_dtype(cfg))
    return {"act_k": z, "act_v": z}


def build_policy(cfg: PolicyConfig) -> nn.Module:
    """The policy module of `cfg.backbone`: MintPolicy ('mint', MINT-30M) or Mint4BPolicy ('paligemma').
    Both expose the methods `decode.py` and training use (encode_context, start_inputs, embed_scale,
    code_inputs, head, prefill, decode_scale, __call__)."""
    if cfg.backbone == "paligemma":
        return Mint4BPolicy(cfg)
    return MintPolicy(cfg)


class MintPolicy(nn.Module):
    cfg: PolicyConfig

    def setup(self):
        cfg, d = self.cfg, self.cfg.width
        dtype = compute_dtype(cfg)
        init = trunc_init(d)
        self.context = ContextEncoder(cfg.context, d, dtype)
        self.transformer = Transformer(
            d,
            cfg.depth,
            cfg.num_heads,
            cfg.head_dim,
            cfg.mlp_dim,
            cfg.conditioning,
            cfg.dropout,
            dtype,
            unroll=cfg.layer_unroll,
        )
        self.level_embedding = self.param("level_embedding", init, (cfg.num_scales + 1, d), jnp.float32)
        self.action_position_embedding = self.param(
            "action_position_embedding", init, (cfg.num_action_tokens, d), jnp.float32
        )
        if cfg.start_token == "learned":
            self.start_embedding = self.param("start_embedding", nn.initializers.zeros, (d,), jnp.float32)
        else:
            self.start_0 = nn.Dense(d, kernel_init=init)
            self.start_1 = nn.Dense(d, kernel_init=init)
        self.code_in_proj = nn.Dense(d, kernel_init=init)
        self.head_norm = nn.LayerNorm(epsilon=1e-6)
        self.head_0 = nn.Dense(d, kernel_init=init)
        self.head_1 = nn.Dense(cfg.codebook_size, kernel_init=init)

    # ------------------------------------------------------------------ pieces
    def encode_context(self, obs: dict, train: bool = False):
        """-> context tokens (B, C, D) with level 0 added, valid (B, C) bool, cond (B, D)."""
        ctx_BCD, valid_BC, cond_BD = self.context(obs, train)
        return ctx_BCD + self.level_embedding[0], valid_BC, cond_BD

    def start_inputs(self, cond_BD):
        """Scale-1 inputs (B, n_1, D)."""
        n1 = self.cfg.scales[0]
        if self.cfg.start_token == "learned":
            s_BD = jnp.broadcast_to(self.start_embedding, cond_BD.shape)
        else:
            s_BD = self.start_1(nn.silu(self.start_0(cond_BD)))
        return jnp.broadcast_to(s_BD[:, None, :], (s_BD.shape[0], n1, s_BD.shape[1]))

    def code_inputs(self, z_BnZ):
        """SDAT next-scale inputs (B, n, Z) -> model inputs (B, n, D)."""
        return self.code_in_proj(z_BnZ.astype(jnp.float32))

    def embed_scale(self, k: int, x_BnD):
        """Add level k+1 and the positions of scale k (0-based) to its inputs."""
        off = sum(self.cfg.scales[:k])
        n = self.cfg.scales[k]
        return x_BnD + self.level_embedding[k + 1] + self.action_position_embedding[off : off + n]

    def head(self, h_BLD):
        h = self.head_norm(h_BLD)
        return self.head_1(nn.silu(self.head_0(h))).astype(jnp.float32)

    # ------------------------------------------------------------------ passes
    def __call__(self, obs: dict, next_inputs_BLZ, train: bool = False):
        """Teacher-forced full pass. `next_inputs_BLZ`: SDAT `teacher_forcing_inputs` (B, n_2+..+n_K, Z).
        Returns (logits (B, L, V) float32, hidden (B, L, D))."""
        cfg = self.cfg
        ctx_BCD, valid_BC, cond_BD = self.encode_context(obs, train)
        parts = [self.embed_scale(0, self.start_inputs(cond_BD))]
        x_BLD = self.code_inputs(next_inputs_BLZ) if cfg.num_scales > 1 else None
        off = 0
        for k in range(1, cfg.num_scales):
            n = cfg.scales[k]
            parts.append(self.embed_scale(k, x_BLD[:, off : off + n]))
            off += n
        c = ctx_BCD.shape[1]
        seq = jnp.concatenate([ctx_BCD] + parts, axis=1)
        mask = masks.attention_mask(valid_BC, cfg.scales)
        h, _ = self.transformer(seq, cond_BD, mask, train=train)
        h_BLD = h[:, c:]
        return self.head(h_BLD), h_BLD

    def prefill(self, ctx_BCD, valid_BC, cond_BD):
        """The context's keys/values + empty action slots: the cache `decode_scale` takes."""
        b, c = valid_BC.shape
        mask = jnp.broadcast_to(valid_BC[:, None, :], (b, c, c))
        _, ctx = self.transformer(ctx_BCD, cond_BD, mask, mode="prefill")
        return {**ctx, **init_action_cache(self.cfg, b)}

    def decode_scale(self, k: int, x_BnD, valid_BC, cond_BD, cache):
        """One cached step: scale k (0-based) inputs (already `embed_scale`d) -> (logits, hidden, cache).
        Keys: the context (its padding hidden), every earlier scale and scale k itself (block-causal)."""
        n = self.cfg.scales[k]
        mask = jnp.broadcast_to(valid_BC[:, None, :], (valid_BC.shape[0], n, valid_BC.shape[1]))
        h, cache = self.transformer(x_BnD, cond_BD, mask, cache, sum(self.cfg.scales[:k]), mode="decode")
        return self.head(h), h, cache
