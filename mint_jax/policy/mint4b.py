"""MINT-4B: PaliGemma (SigLIP + Gemma-2B) context prefix, a Gemma-300M action expert for the
next-scale SDAT tokens, one shared attention (REFERENCE-policy §5.8).

Letters: B batch, C prefix tokens (images + prompt), K scales, n_k tokens of scale k,
L = sum n_k action tokens, W expert width, V codebook size, Z code dim.

    policy = build_policy(cfg)            # cfg.backbone == "paligemma"  (policy/model.py)
    logits_BLV, h_BLW = policy.apply({"params": p}, obs, next_inputs_BLZ)          # teacher-forced pass
    out = decode.generate(policy, sdat, {"policy": p, "tokenizer": tp}, obs, rng)  # KV-cached, in jit

Sequence = [prefix (expert 0: images + prompt, bidirectional) ; scale 1 ; ... ; scale K (expert 1)].
The mask is `masks.attention_mask` (the openpi cumsum rule with `att_masks = [0]*C + sum_k [1, 0, ...]`
gives the same on valid rows); RoPE positions `cumsum(valid) - 1`, so every action token has its own
position after the last valid prefix token.

Action-token inputs: scale 1 = a learned start vector `sos` (zeros at init, as REF's SOS parameter)
repeated n_1 times; scale k+1 = `code_in_proj`(SDAT input AREA(f_hat_k)); plus `level_embedding[k]`
(suffix only). Head: `code_out_proj` (W -> V) on the expert's final-normed outputs.

Inference (`decode.generate`): the prefix runs once through expert 0 and its keys/values are the cache;
each scale runs only the expert on its n_k tokens against [prefix ; earlier scales] (the cache grows by
concatenation; shapes are static per scale, so the K-step loop traces to one program).

Parameter tree: PaliGemma/{img, llm} exactly as a π0.5 checkpoint (`interop/openpi.py` loads it),
plus sos, level_embedding, code_in_proj, code_out_proj (and adarms_cond when the expert uses π0.5's
adaRMS norms: one learned condition vector).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import linen as nn

from mint_jax.models.paligemma import (
    PaliGemma,
    PaliGemmaConfig,
    prefix_attention,
    prefix_positions,
)
from mint_jax.models.siglip import to_unit_range
from mint_jax.policy import masks
from mint_jax.policy.config import PolicyConfig


def paligemma_config(cfg: PolicyConfig) -> PaliGemmaConfig:
    if cfg.paligemma == "dummy":
        return PaliGemmaConfig.dummy(expert_adarms=cfg.expert_adarms)
    return PaliGemmaConfig.pi05(expert=cfg.expert, expert_adarms=cfg.expert_adarms)


def _dtype(cfg: PolicyConfig):
    return jnp.bfloat16 if cfg.dtype == "bfloat16" else jnp.float32


class Mint4BPolicy(nn.Module):
    cfg: PolicyConfig

    def setup(self):
        cfg = self.cfg
        self.pg_cfg = paligemma_config(cfg)
        w = self.pg_cfg.expert.width
        init = nn.initializers.normal(0.02)
        self.PaliGemma = PaliGemma(self.pg_cfg, _dtype(cfg), cfg.remat, cfg.layer_unroll, cfg.attention)
        self.sos = self.param("sos", nn.initializers.zeros, (w,), jnp.float32)
        self.level_embedding = self.param("level_embedding", init, (cfg.num_scales, w), jnp.float32)
        self.code_in_proj = nn.Dense(w, kernel_init=nn.initializers.lecun_normal(), dtype=_dtype(cfg))
        self.code_out_proj = nn.Dense(cfg.codebook_size, kernel_init=init, dtype=_dtype(cfg))
        if cfg.expert_adarms:
            self.adarms_cond = self.param("adarms_cond", nn.initializers.zeros, (w,), jnp.float32)

    # ------------------------------------------------------------------ pieces (decode.py's interface)
    def encode_context(self, obs: dict, train: bool = False):
        """-> prefix embeddings (B, C, D0), valid (B, C), cond (B, 0) (4B has no pooled condition)."""
        ctx = self.cfg.context
        images = {c: to_unit_range(obs["images"][c]) for c in ctx.cameras}
        masks_ = {c: obs.get("image_masks", {}).get(c) for c in ctx.cameras}
        x, valid = self.PaliGemma.embed_prefix(images, masks_, obs["text_ids"], obs["text_mask"])
        return x, valid, jnp.zeros((x.shape[0], 0), jnp.float32)

    def start_inputs(self, cond_BD):
        n1 = self.cfg.scales[0]
        return jnp.broadcast_to(self.sos, (cond_BD.shape[0], n1, self.sos.shape[0]))

    def code_inputs(self, z_BnZ):
        return self.code_in_proj(z_BnZ.astype(jnp.float32))

    def embed_scale(self, k: int, x_BnW):
        return x_BnW + self.level_embedding[k].astype(x_BnW.dtype)

    def head(self, h_BLW):
        return self.code_out_proj(h_BLW).astype(jnp.float32)

    def _conds(self, b: int):
        if not self.cfg.expert_adarms:
            return None
        return [None, jnp.broadcast_to(self.adarms_cond, (b, self.adarms_cond.shape[0]))]

    # ------------------------------------------------------------------ passes
    def __call__(self, obs: dict, next_inputs_BLZ, train: bool = False):
        """Teacher-forced joint pass -> (logits (B, L, V) float32, expert hidden (B, L, W))."""
        cfg = self.cfg
        x_BCD, valid_BC, cond = self.encode_context(obs, train)
        b, c = valid_BC.shape
        parts = [self.embed_scale(0, self.start_inputs(cond))]
        if cfg.num_scales > 1:
            z = self.code_inputs(next_inputs_BLZ)
            off = 0
            for k in range(1, cfg.num_scales):
                parts.append(self.embed_scale(k, z[:, off : off + cfg.scales[k]]))
                off += cfg.scales[k]
        suffix = jnp.concatenate([p.astype(x_BCD.dtype) for p in parts], axis=1)
        mask = masks.attention_mask(valid_BC, cfg.scales)
        n_valid = valid_BC.sum(axis=1, keepdims=True).astype(jnp.int32)
        pos = jnp.concatenate([prefix_positions(valid_BC), n_valid + jnp.arange(cfg.num_action_tokens)[None]], axis=1)
        (_, h), _ = self.PaliGemma.llm_call([x_BCD, suffix], pos, mask, self._conds(b))
        return self.head(h), h

    def prefill(self, x_BCD, valid_BC, cond_BD):
        """The prefix through expert 0 -> its KV cache (k, v), each (L, B, C, K, H)."""
        conds = None if not self.cfg.expert_adarms else [None, None]
        _, kv = self.PaliGemma.llm_call([x_BCD, None], prefix_positions(valid_BC), prefix_attention(valid_BC), conds)
        return kv

    def decode_scale(self, k: int, x_BnW, valid_BC, cond_BD, cache):
        """Scale k (0-based) through the expert against the cache -> (logits, hidden, cache + scale k)."""
        b = valid_BC.shape[0]
        off, n = sum(self.cfg.scales[:k]), self.cfg.scales[k]
        pos = valid_BC.sum(axis=1, keepdims=True).astype(jnp.int32) + off + jnp.arange(n)[None]
        mask = masks.decode_step_mask(valid_BC, self.cfg.scales, k + 1)
        (_, h), cache = self.PaliGemma.llm_call([None, x_BnW], pos, mask, self._conds(b), cache)
        return self.head(h), h, cache
