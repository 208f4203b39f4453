"""PaliGemma as π0 / π0.5 use it: SigLIP image tokens + Gemma token embeddings form a bidirectional
prefix, and a mixture-of-experts Gemma runs it (with an action expert for the suffix).

Letters: B batch, P prefix tokens, I image tokens per camera, T prompt tokens, D LLM width.

    pg = PaliGemma(PaliGemmaConfig.pi05(), dtype=jnp.bfloat16)
    x_BPD, mask_BP = pg.apply(p, images, image_masks, tokens_BT, token_mask_BT, method=PaliGemma.embed_prefix)
    (out, _), kv = pg.apply(p, [x_BPD, None], positions(mask_BP), prefix_attention(mask_BP), method=PaliGemma.llm_call)

Parameter tree (openpi's): `img/...` (mint_jax/models/siglip.py, head projecting to the LLM width),
`llm/...` (mint_jax/models/gemma.py). Under a parent module named `PaliGemma` this is exactly
`PaliGemma/img/...`, `PaliGemma/llm/...` of a π0.5 checkpoint.

Prefix = [camera 1 tokens ; ... ; camera n tokens ; prompt tokens], each camera's tokens valid where its
image mask is True, prompt tokens where the prompt mask is; all prefix tokens attend each other
bidirectionally (openpi `make_attn_mask` with `ar_mask` all False); positions = cumsum(valid) - 1.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
from flax import linen as nn

from mint_jax.errors import ConfigError
from mint_jax.models import gemma
from mint_jax.models.siglip import SigLIP, SigLIPConfig

Dtype = Any


@dataclasses.dataclass(frozen=True)
class PaliGemmaConfig:
    siglip: SigLIPConfig
    llm: gemma.GemmaConfig  # expert 0
    expert: gemma.GemmaConfig | None  # expert 1 (None: the LLM alone)
    expert_adarms: bool = False  # π0.5's expert uses adaRMS norms; MINT's plain RMSNorm by default
    vocab_size: int = gemma.PALIGEMMA_VOCAB_SIZE

    def __post_init__(self):
        if self.siglip.head_dim != self.llm.width:
            raise ConfigError(f"SigLIP head width {self.siglip.head_dim} must equal the LLM width {self.llm.width}")

    @staticmethod
    def pi05(expert: str = "gemma_300m", expert_adarms: bool = False) -> PaliGemmaConfig:
        """The real sizes: SigLIP So400m/14 at 224 + Gemma-2B (+ the 300M expert)."""
        return PaliGemmaConfig(
            SigLIPConfig.so400m(head_dim=2048), gemma.get_config("gemma_2b"), gemma.get_config(expert), expert_adarms
        )

    @staticmethod
    def dummy(expert_adarms: bool = False, vocab_size: int = 2048) -> PaliGemmaConfig:
        """The π0.5 tiny fixture's sizes (SigLIP width 32 depth 2; Gemma `dummy` for both experts)."""
        sig = SigLIPConfig(width=32, depth=2, mlp_dim=64, num_heads=2, patch=14, image_size=224, head_dim=64)
        return PaliGemmaConfig(sig, gemma.get_config("dummy"), gemma.get_config("dummy"), expert_adarms, vocab_size)

    @property
    def experts(self) -> tuple[gemma.GemmaConfig, ...]:
        return (self.llm,) if self.expert is None else (self.llm, self.expert)


def prefix_positions(valid_BP):
    """RoPE positions: every valid token its own index, pads repeat the previous one."""
    return jnp.cumsum(valid_BP.astype(jnp.int32), axis=1) - 1


def prefix_attention(valid_BP):
    """(B, P, P) bidirectional prefix mask over valid tokens (openpi blanks pad rows too)."""
    return valid_BP[:, None, :] & valid_BP[:, :, None]


class PaliGemma(nn.Module):
    cfg: PaliGemmaConfig
    dtype: Dtype = jnp.bfloat16
    remat: str = "nothing_saveable"
    unroll: int = 1  # layers per loop iteration in SigLIP and Gemma (large: no loop, for GPU inference)
    attention: str = "einsum"  # the LLM's attention (`gemma.ATTENTION_IMPLS`)

    def setup(self):
        c = self.cfg
        self.img = SigLIP(c.siglip, self.dtype, self.unroll, self.remat)
        adarms = (False,) if c.expert is None else (False, c.expert_adarms)
        self.llm = gemma.Gemma(
            c.experts, adarms, c.vocab_size, self.dtype, self.remat, unroll=self.unroll, attention=self.attention
        )

    def embed_images(self, images_BHWC):
        tokens, _ = self.img(images_BHWC)
        return tokens.astype(self.dtype)

    def embed_prefix(self, images: Mapping[str, Any], image_masks: Mapping[str, Any], tokens_BT, token_mask_BT):
        """images: camera -> (B, H, W, 3) float in [-1, 1]; image_masks: camera -> (B,) bool (missing: all
        valid); prompt tokens (B, T) int with mask (B, T). -> (x (B, P, D), valid (B, P) bool)."""
        if not images:
            raise ConfigError("PaliGemma prefix needs at least one camera image")
        cams = list(images)
        shapes = {tuple(jnp.shape(images[c])) for c in cams}
        if len(shapes) == 1:  # every camera slot through SigLIP in one batched call (one launch per layer)
            x_all = self.embed_images(jnp.concatenate([images[c] for c in cams], axis=0))
            per_cam = dict(zip(cams, jnp.split(x_all, len(cams), axis=0)))
        else:  # cameras of different sizes: one call each
            per_cam = {c: self.embed_images(images[c]) for c in cams}
        xs, valid = [], []
        for cam in cams:
            x = per_cam[cam]
            b, n = x.shape[:2]
            m = image_masks.get(cam) if image_masks else None
            m = jnp.ones((b,), bool) if m is None else jnp.asarray(m, bool).reshape(b)
            xs.append(x), valid.append(jnp.broadcast_to(m[:, None], (b, n)))
        xs.append(self.llm.embed(tokens_BT)), valid.append(jnp.asarray(token_mask_BT, bool))
        return jnp.concatenate(xs, axis=1), jnp.concatenate(valid, axis=1)

    def llm_call(self, xs, positions_BT, mask_BTS, conds=None, kv_cache=None):
        return self.llm(xs, positions_BT, mask_BTS, conds, kv_cache)

    def __call__(self, images, image_masks, tokens_BT, token_mask_BT, suffix_BSD=None, suffix_mask_BSS=None):
        """Init helper / training-style joint pass: prefix (+ an optional expert-1 suffix that sees the whole
        prefix and itself by `suffix_mask_BSS`). Returns (prefix_out, suffix_out, kv)."""
        x_BPD, valid_BP = self.embed_prefix(images, image_masks, tokens_BT, token_mask_BT)
        if self.cfg.expert is None or suffix_BSD is None:
            (out,), kv = self.llm(
                [x_BPD] + ([None] if self.cfg.expert else []), prefix_positions(valid_BP), prefix_attention(valid_BP)
            )
            return out, None, kv
        b, s = suffix_BSD.shape[:2]
        p = valid_BP.shape[1]
        top = jnp.concatenate([prefix_attention(valid_BP), jnp.zeros((b, p, s), bool)], axis=2)
        bottom = jnp.concatenate([jnp.broadcast_to(valid_BP[:, None, :], (b, s, p)), suffix_mask_BSS], axis=2)
        pos = jnp.concatenate(
            [prefix_positions(valid_BP), valid_BP.sum(axis=1, keepdims=True) + jnp.arange(s)[None]], axis=1
        )
        cond = [None, jnp.zeros((b, self.cfg.expert.width), self.dtype)] if self.cfg.expert_adarms else None
        (out, sfx), kv = self.llm([x_BPD, suffix_BSD], pos, jnp.concatenate([top, bottom], axis=1), cond)
        return out, sfx, kv
