"""The context prefix: cameras, proprio state and language -> tokens (B, C, D), validity, condition.

Letters: B batch, P tokens per camera, C context tokens, D width, Lt language tokens.

Observation (device arrays; `policy/observation.py` builds it from a loader batch or a raw dict):

    images      {camera: (B, H, W, 3) uint8}      image_masks {camera: (B,) bool}
    state       (B, state_dim) float32             (normalised, zero-padded)
    text_ids    (B, Lt) int32, text_mask (B, Lt)  (tokenised on the host: bytes or BERT word pieces)

Context tokens, in this order (MINT-Light's layout):

    camera c:  Enc(image_c) -> LN -> Dense(D) -> SiLU -> Dense(D)  + patch position + camera emb + modality 0
               (Enc: the small conv encoder, trained; or frozen SigLIP pre-logit patch features loaded
               from a π0.5 / PaliGemma checkpoint's `PaliGemma/img`, and/or frozen DINOv2 patch tokens from
               HF safetensors, concatenated per patch)
    state:     Dense(128) -> SiLU -> Dense(D)                       + modality 1       (1 token)
    language:  Embed(bytes) or LN -> Dense(D) of a frozen BERT       + position + modality 2

A missing camera (image_masks False) hides its tokens from attention; padded language tokens are
hidden the same way. The condition (FiLM / AdaLN input, and the 'cond' start token) is
Dense(masked mean of the language tokens) + Dense(state), or a learned vector when neither exists.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

from mint_jax.interop.openpi import siglip_config
from mint_jax.models.bert import FrozenBert
from mint_jax.models.byte_text import VOCAB as BYTE_VOCAB
from mint_jax.models.dinov2 import Dinov2Config, FrozenDinov2
from mint_jax.models.siglip import SigLIP, to_unit_range
from mint_jax.models.small_vision import SmallConvEncoder
from mint_jax.policy.config import ContextConfig
from mint_jax.policy.transformer import trunc_init

Dtype = Any


def _mlp(x, width: int, hidden: int, name: str, dtype):
    init = trunc_init(width)
    x = nn.Dense(hidden, kernel_init=init, dtype=dtype, name=f"{name}_0")(x)
    return nn.Dense(width, kernel_init=init, dtype=dtype, name=f"{name}_1")(nn.silu(x))


def masked_mean(x_BLD, mask_BL):
    m = mask_BL.astype(jnp.float32)[..., None]
    return jnp.sum(x_BLD * m, axis=1) / jnp.maximum(jnp.sum(m, axis=1), 1.0)


class ContextEncoder(nn.Module):
    cfg: ContextConfig
    width: int
    dtype: Dtype = jnp.float32

    def vision_features(self, imgs_BHWC):
        """uint8 images -> (B, P, C) features: the small encoder (trained) or a frozen SigLIP."""
        cfg = self.cfg
        if cfg.vision == "small":
            return SmallConvEncoder(cfg.patch, cfg.vision_width, self.dtype, name="vision")(imgs_BHWC)
        feats = []
        if "siglip" in cfg.vision:
            scfg = siglip_config(cfg.vision_encoder_path)
            if tuple(cfg.image_size) != (scfg.image_size, scfg.image_size) or cfg.patch != scfg.patch:
                raise ValueError(
                    f"ContextConfig image_size {cfg.image_size} / patch {cfg.patch} must be the SigLIP's "
                    f"({scfg.image_size}, patch {scfg.patch}) of {cfg.vision_encoder_path}"
                )
            feats.append(SigLIP(scfg, self.dtype, name="vision_encoder")(to_unit_range(imgs_BHWC))[0])
        if "dinov2" in cfg.vision:
            dcfg = Dinov2Config.from_dir(cfg.dinov2_path)
            if cfg.patch != dcfg.patch_size:
                raise ValueError(f"ContextConfig patch {cfg.patch} must be DINOv2's patch {dcfg.patch_size}")
            feats.append(FrozenDinov2(cfg.dinov2_path, name="dinov2_encoder")(imgs_BHWC))
        if feats:
            return jax.lax.stop_gradient(jnp.concatenate([f.astype(jnp.float32) for f in feats], axis=-1))
        raise NotImplementedError(f"vision encoder '{cfg.vision}' is not built yet (built: small, siglip)")

    @nn.compact
    def __call__(self, obs: dict, train: bool = False):
        cfg, d = self.cfg, self.width
        init = trunc_init(d)
        modality = self.param("modality_embedding", init, (3, d), jnp.float32)
        toks, valid = [], []
        b = None

        if cfg.vision != "none":
            cam_emb = self.param("camera_embedding", init, (len(cfg.cameras), d), jnp.float32)
            pos_emb = self.param("patch_position_embedding", init, (cfg.tokens_per_camera, d), jnp.float32)
            imgs = jnp.concatenate([obs["images"][c] for c in cfg.cameras], axis=0)  # one encoder call
            b = obs["images"][cfg.cameras[0]].shape[0]
            feats = self.vision_features(imgs).astype(jnp.float32)
            feats = nn.LayerNorm(epsilon=1e-6, name="vision_norm")(feats)
            feats = _mlp(feats, d, d, "vision_proj", self.dtype).astype(jnp.float32)
            for i, c in enumerate(cfg.cameras):
                t = feats[i * b : (i + 1) * b] + pos_emb + cam_emb[i] + modality[0]
                toks.append(t)
                valid.append(jnp.broadcast_to(obs["image_masks"][c][:, None], t.shape[:2]))

        cond_parts = []
        if cfg.state_dim:
            s = obs["state"].astype(jnp.float32)
            b = s.shape[0]
            st = _mlp(s, d, 128, "state_proj", self.dtype).astype(jnp.float32)
            toks.append(st[:, None] + modality[1])
            valid.append(jnp.ones((b, 1), bool))
            cond_parts.append(nn.Dense(d, kernel_init=init, name="cond_state")(st))

        if cfg.text != "none":
            ids, mask = obs["text_ids"], obs["text_mask"].astype(bool)
            b = ids.shape[0]
            if cfg.text == "bytes":
                emb = nn.Embed(BYTE_VOCAB, d, embedding_init=init, name="text_embedding")(ids)
            else:
                if not cfg.text_encoder_path:
                    raise ValueError("ContextConfig.text='bert' needs text_encoder_path (HF BERT folder)")
                hid = FrozenBert(cfg.text_encoder_path, name="text_encoder")(ids, mask)
                emb = nn.Dense(d, kernel_init=init, name="text_proj")(
                    nn.LayerNorm(epsilon=1e-6, name="text_norm")(jax.lax.stop_gradient(hid))
                )
            tpos = self.param("text_position_embedding", init, (cfg.max_text_len, d), jnp.float32)
            emb = emb.astype(jnp.float32) + tpos[: ids.shape[1]] + modality[2]
            if cfg.text_tokens:
                toks.append(emb)
                valid.append(mask)
            pooled = nn.LayerNorm(epsilon=1e-6, name="cond_text_norm")(masked_mean(emb, mask))
            cond_parts.append(nn.Dense(d, kernel_init=init, name="cond_text")(pooled))

        if b is None:
            raise ValueError("the context is empty: enable vision, state or text in ContextConfig")
        if cond_parts:
            cond = sum(cond_parts)
        else:
            cond = jnp.broadcast_to(self.param("cond_default", nn.initializers.zeros, (d,), jnp.float32), (b, d))
        return jnp.concatenate(toks, axis=1), jnp.concatenate(valid, axis=1), cond
