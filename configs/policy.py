"""Policy presets: one `PolicyTrainConfig` per named run, each with a `dummy` twin.

    mint train policy --config mint30m_libero --workdir runs/mint30m --tokenizer runs/sdat_libero
    mint train policy --config mint30m_dummy --workdir /tmp/mint30m_dummy --tokenizer /tmp/sdat_dummy

    from configs.policy import get_preset
    cfg = get_preset("mint30m_libero", data_root="/data/rlds")

MINT-30M (the paper's table): 8 transformer layers, width 256, 12 attention heads (head dim 32: the
table's 12 heads do not divide 256, so attention runs at 12 x 32 = 384 inner width), MLP 1024;
FiLM conditioning on the pooled instruction + state; AdamW lr 3e-4, betas (0.9, 0.95), weight decay
0.01, batch 128. Not in the paper, taken from the authors' release (MINT-Light): 1000 warm-up steps,
cosine to 0.3 lr, gradient clip 2.0, parameter EMA 0.999 (inference uses it), top-k 3 sampling,
the start token as an MLP of the condition, intent = hidden state at scale 1. The paper's frozen
SigLIP + DINOv2 + BERT encoders need their weights; the default here is the from-scratch small conv
encoder and byte-level text (`ContextConfig`), so the preset runs without downloads.

MINT-Zero (`*_zero`): the same with no language in the context (the paper's language-free variant,
used with intent injection: `mint_jax/policy/injection.py`).

Expected results: full presets were not trained here ("not measured here"); the dummy presets'
measured figures are in their docstrings.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable

from configs import data as data_presets
from mint_jax.errors import ConfigError
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.train.optim import OptimConfig
from mint_jax.train.policy import PolicyTrainConfig


def mint30m_optim(warmup_steps: int = 1000) -> OptimConfig:
    return OptimConfig(lr=3e-4, b1=0.9, b2=0.95, weight_decay=0.01, grad_clip=2.0, schedule="warmup_cosine",
                       warmup_steps=warmup_steps, warmup_start_factor=0.0, final_lr_factor=0.3,
                       model_ema=0.999, model_ema_warmup=True)


def mint30m_policy(**kw) -> PolicyConfig:
    ctx = kw.pop("context", ContextConfig(image_size=(224, 224), patch=16, vision_width=256, text="bytes",
                                          max_text_len=128, state_dim=8))
    return PolicyConfig(context=ctx, width=256, depth=8, num_heads=12, head_dim=32, mlp_dim=1024,
                        conditioning="film", scales=(1, 2, 4), codebook_size=512, code_dim=32,
                        start_token="cond", intent="hidden", **kw)


def mint30m_libero(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M on the four LIBERO suites (H = 16, SDAT `sdat_libero`: codebook 512 x 32, scales 1/2/4).

    Run: `mint train policy --config mint30m_libero --workdir runs/mint30m --tokenizer runs/sdat_libero`
    (train the tokenizer first; statistics come from the tokenizer's checkpoint). 100k steps at batch
    128 (the release trains LIBERO for 100k steps). Hardware: one accelerator; CPU is far too slow.
    Expected: not measured here (the paper reports 97.4% average LIBERO success for MINT-30M with its
    frozen pretrained encoders: `mint30m_libero_paper`)."""
    data = data_presets.libero(data_root).replace(batch_size=128, image_size=(224, 224))
    return PolicyTrainConfig(name="mint30m_libero", policy=mint30m_policy(), data=data, optim=mint30m_optim(),
                             tokenizer=None, steps=100_000, log_every=100, checkpoint_every=5_000,
                             eval_every=5_000, eval_batch=128)


def _weights(name: str) -> str:
    return os.path.join(os.path.expanduser(os.environ.get("MINT_WEIGHTS", "~/mint_weights")), name)


def mint30m_libero_paper(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M with the paper's frozen encoders: SigLIP So400m/14 (from a π0.5 / PaliGemma openpi
    checkpoint, `$MINT_WEIGHTS/pi05_base`) + DINOv2 ViT-L/14 (HF folder `$MINT_WEIGHTS/dinov2-large`)
    patch features concatenated (OpenVLA's fused backbone), and a frozen BERT (HF folder
    `$MINT_WEIGHTS/bert-base-uncased`; any BERT-family folder with tokenizer.json works, e.g. MiniLM).
    Weights are not downloadable from here: put them there yourself. Expected: not measured here."""
    base = mint30m_libero(data_root)
    ctx = dataclasses.replace(base.policy.context, vision="siglip+dinov2", patch=14,
                              vision_encoder_path=_weights("pi05_base"), dinov2_path=_weights("dinov2-large"),
                              text="bert", text_encoder_path=_weights("bert-base-uncased"), max_text_len=64)
    return base.replace(name="mint30m_libero_paper", policy=base.policy.replace(context=ctx))


def mint30m_zero_libero(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-Zero-30M: `mint30m_libero` without language (for one-shot intent injection)."""
    base = mint30m_libero(data_root)
    ctx = dataclasses.replace(base.policy.context, text="none")
    return base.replace(name="mint30m_zero_libero", policy=base.policy.replace(context=ctx))


def _dummy_policy(**kw) -> PolicyConfig:
    ctx = ContextConfig(image_size=(64, 64), patch=16, vision_width=32, text=kw.pop("text", "bytes"),
                        max_text_len=96, state_dim=8)
    return PolicyConfig(context=ctx, width=64, depth=2, num_heads=4, head_dim=16, mlp_dim=128,
                        conditioning="film", scales=(1, 2, 4), codebook_size=64, code_dim=8, **kw)


def mint30m_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """Tiny twin for tests and laptops: width 64, 2 layers, 64^2 images, the LIBERO fixture, H = 8,
    tokenizer `sdat_dummy` (codebook 64 x 8, scales 1/2/4), batch 16, lr 1e-3 constant, 300 steps.

    Run: `mint train tokenizer --config sdat_dummy --workdir /tmp/sdat_dummy` then
    `mint train policy --config mint30m_dummy --workdir /tmp/mint30m_dummy --tokenizer /tmp/sdat_dummy`.
    Measured: see tests/test_policy_train.py (the overfitting check) and the README."""
    data = data_presets.dummy(data_root).replace(batch_size=16)
    optim = OptimConfig(lr=1e-3, b1=0.9, b2=0.95, weight_decay=0.0, grad_clip=2.0, schedule="constant",
                        model_ema=0.9, model_ema_warmup=True)
    return PolicyTrainConfig(name="mint30m_dummy", policy=_dummy_policy(), data=data, optim=optim,
                             tokenizer=None, steps=300, log_every=50, checkpoint_every=300, eval_every=0,
                             eval_batch=32, augment=True)


def mint30m_zero_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """`mint30m_dummy` without language (MINT-Zero)."""
    return mint30m_dummy(data_root).replace(name="mint30m_zero_dummy", policy=_dummy_policy(text="none"))


def _sim_policy(width: int, depth: int, heads: int, mlp: int, codebook: int, code_dim: int) -> PolicyConfig:
    # the instruction conditions through FiLM only (`text_tokens=False`): the context is one state token
    ctx = ContextConfig(vision="none", text="bytes", max_text_len=64, text_tokens=False, state_dim=16)
    return PolicyConfig(context=ctx, width=width, depth=depth, num_heads=heads, head_dim=width // heads,
                        mlp_dim=mlp, conditioning="film", scales=(1, 2, 4), codebook_size=codebook,
                        code_dim=code_dim, start_token="cond", intent="hidden")


def mint30m_sim(data_root: str | None = None, steps: int = 1500) -> PolicyTrainConfig:
    """The quickstart's policy: MINT-30M's architecture at width 128 / 4 layers (~1M parameters, to
    train on 2 CPU cores in minutes) on MJX demonstrations (`mint sim demos`), 16-D state + byte-level
    instruction, no cameras (`configs/data.py:sim`), SDAT `sdat_sim` (codebook 128 x 16, H = 8).
    Run: `mint train policy --config mint30m_sim --workdir runs/mint_sim --tokenizer runs/sdat_sim
    --dataset DEMOS_DIR`, then `mint eval mjx --checkpoint runs/mint_sim --out runs/eval`.
    Expected: `make quickstart` measures and reports the MJX success rate (README)."""
    data = data_presets.sim(data_root).replace(batch_size=64)
    optim = OptimConfig(lr=1e-3, b1=0.9, b2=0.95, weight_decay=0.01, grad_clip=2.0, schedule="warmup_cosine",
                        warmup_steps=50, warmup_start_factor=0.0, final_lr_factor=0.1,
                        model_ema=0.99, model_ema_warmup=True)
    return PolicyTrainConfig(name="mint30m_sim", policy=_sim_policy(128, 4, 4, 512, 128, 16), data=data,
                             optim=optim, tokenizer=None, steps=steps, log_every=100, checkpoint_every=steps,
                             keep_checkpoints=1, eval_every=0, eval_batch=128, augment=False)


def mint30m_sim_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """`mint30m_sim` at test size (width 32, 1 layer, 20 steps; tests/test_quickstart.py)."""
    return mint30m_sim(data_root, steps=20).replace(name="mint30m_sim_dummy",
                                                    policy=_sim_policy(32, 1, 2, 64, 128, 16), eval_batch=32)


PRESETS: dict[str, Callable[..., PolicyTrainConfig]] = {
    "mint30m_sim": mint30m_sim, "mint30m_sim_dummy": mint30m_sim_dummy,
    "mint30m_libero": mint30m_libero, "mint30m_libero_paper": mint30m_libero_paper,
    "mint30m_zero_libero": mint30m_zero_libero,
    "mint30m_dummy": mint30m_dummy, "mint30m_zero_dummy": mint30m_zero_dummy,
}


def get_preset(name: str, *, data_root: str | None = None) -> PolicyTrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown policy preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    return PRESETS[name](data_root)
