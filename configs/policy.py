"""Policy presets: one `PolicyTrainConfig` per named run, each with a `dummy` twin.

    mint train policy --config mint30m_libero --workdir runs/mint30m --tokenizer runs/sdat_libero
    mint train policy --config mint30m_dummy --workdir /tmp/mint30m_dummy --tokenizer /tmp/sdat_dummy

    from mint_jax.configs.policy import get_preset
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
from collections.abc import Callable

from mint_jax.configs import data as data_presets
from mint_jax.errors import ConfigError
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.train.config import OptimConfig, PolicyTrainConfig


def mint30m_optim(warmup_steps: int = 1000) -> OptimConfig:
    return OptimConfig(
        lr=3e-4,
        b1=0.9,
        b2=0.95,
        weight_decay=0.01,
        grad_clip=2.0,
        schedule="warmup_cosine",
        warmup_steps=warmup_steps,
        warmup_start_factor=0.0,
        final_lr_factor=0.3,
        model_ema=0.999,
        model_ema_warmup=True,
    )


def mint30m_policy(**kw) -> PolicyConfig:
    ctx = kw.pop(
        "context",
        ContextConfig(image_size=(224, 224), patch=16, vision_width=256, text="bytes", max_text_len=128, state_dim=8),
    )
    return PolicyConfig(
        context=ctx,
        width=256,
        depth=8,
        num_heads=12,
        head_dim=32,
        mlp_dim=1024,
        conditioning="film",
        **{"scales": (1, 2, 4), "codebook_size": 512, "code_dim": 32, **kw},  # LIBERO's tokens unless given
        start_token="cond",
        intent="hidden",
    )


def mint30m_libero(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M on the four LIBERO suites (H = 16, SDAT `sdat_libero`: codebook 512 x 32, scales 1/2/4).

    Run: `mint train policy --config mint30m_libero --workdir runs/mint30m --tokenizer runs/sdat_libero`
    (train the tokenizer first; statistics: the tokenizer's, same data: `train/norm_stats.py`). 100k steps at
    batch 128 (the release trains LIBERO for 100k steps). Hardware: one accelerator; CPU is far too slow.
    Expected: not measured here (the paper reports 97.4% average LIBERO success for MINT-30M with its
    frozen pretrained encoders: `mint30m_libero_paper`)."""
    data = data_presets.libero(data_root).replace(batch_size=128, image_size=(224, 224))
    return PolicyTrainConfig(
        name="mint30m_libero",
        policy=mint30m_policy(),
        data=data,
        optim=mint30m_optim(),
        tokenizer=None,
        steps=100_000,
        log_every=100,
        checkpoint_every=5_000,
        eval_every=5_000,
        eval_batch=128,
    )


# The token layout of the paper's BridgeV2 tokenizer (`configs/tokenizer.py: sdat_bridge`, the paper's SDAT table):
# the Bridge presets and the LIBERO fine-tuning presets that start from them use it.
BRIDGE_TOKENS = {"scales": (1, 2, 3, 4), "codebook_size": 1024, "code_dim": 64}


def mint30m_bridge(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M pretraining on BridgeData V2 (`bridge_dataset` 1.0.0) on the tokens of SDAT `sdat_bridge`
    (codebook 1024 x 64, scales 1/2/3/4: `BRIDGE_TOKENS`).

    Run: `mint train tokenizer --config sdat_bridge --workdir runs/sdat_bridge`, then `mint train policy --config
    mint30m_bridge --workdir runs/mint30m_bridge --tokenizer runs/sdat_bridge --resume` (on a cluster:
    `launch/slurm.sh --nodes N -- ...`; the batch is global). Batch 256, 200k steps. Hardware: one 80 GB GPU trains
    it; several hosts shorten it (data parallel). Runtime (an estimate,
    not a measured run): the batch-256 context pass took 94 ms on an H100 (`benchmarks/policy_latency.py`),
    so a train step is ~0.3 s and 200k steps ~17 h on one H100, if the input pipeline keeps up (~850 decoded
    frames/s: a host with 16+ cores). Expected metric: not measured here (the paper reports downstream
    success after Bridge pretraining, no loss target)."""
    data = data_presets.bridge(data_root).replace(batch_size=256, image_size=(224, 224))
    return PolicyTrainConfig(
        name="mint30m_bridge",
        policy=mint30m_policy(**BRIDGE_TOKENS),
        data=data,
        optim=mint30m_optim(),
        tokenizer=None,
        steps=200_000,
        log_every=100,
        checkpoint_every=5_000,
        eval_every=10_000,
        eval_batch=128,
    )


def mint30m_libero_from_bridge(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M fine-tuned on the four LIBERO suites from a `mint30m_bridge` checkpoint (its architecture and token
    layout, `BRIDGE_TOKENS`; its frozen `sdat_bridge` tokenizer; LIBERO's own statistics: `train/norm_stats.py`).

    Run: `mint train policy --config mint30m_libero_from_bridge --workdir runs/mint30m_libero_ft --init-from
    runs/mint30m_bridge` (`@STEP` picks a step), then `mint eval libero --checkpoint runs/mint30m_libero_ft`.
    30k steps at batch 128 (the paper's LIBERO iteration count), the optimizer of `mint30m_libero`, fresh.
    Hardware: one accelerator. Dummy twin: `mint30m_dummy` with `--dataset` and `--init-from`
    (tests/test_finetune.py). Expected: not measured here."""
    base = mint30m_libero(data_root)
    return base.replace(name="mint30m_libero_from_bridge", policy=mint30m_policy(**BRIDGE_TOKENS), steps=30_000)


def _weights(name: str) -> str:
    return os.path.join(os.path.expanduser(os.environ.get("MINT_WEIGHTS", "~/mint_weights")), name)


def mint30m_libero_paper(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M with the paper's frozen encoders: SigLIP So400m/14 (from a π0.5 / PaliGemma openpi
    checkpoint, `$MINT_WEIGHTS/pi05_base`) + DINOv2 ViT-L/14 (HF folder `$MINT_WEIGHTS/dinov2-large`)
    patch features concatenated (OpenVLA's fused backbone), and a frozen BERT (HF folder
    `$MINT_WEIGHTS/bert-base-uncased`; any BERT-family folder with tokenizer.json works, e.g. MiniLM).
    Weights are not downloadable from here: put them there yourself. Run: `mint train policy --config
    mint30m_libero_paper --workdir runs/mint30m_paper --tokenizer runs/sdat_libero`. Expected: not measured here."""
    base = mint30m_libero(data_root)
    ctx = dataclasses.replace(
        base.policy.context,
        vision="siglip+dinov2",
        patch=14,
        vision_encoder_path=_weights("pi05_base"),
        dinov2_path=_weights("dinov2-large"),
        text="bert",
        text_encoder_path=_weights("bert-base-uncased"),
        max_text_len=64,
    )
    return base.replace(name="mint30m_libero_paper", policy=base.policy.replace(context=ctx))


def mint30m_libero130(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M on LIBERO-130 (the four suites + LIBERO-90), as the authors' `MINT-light-libero-130` was trained.

    Run: `mint train policy --config mint30m_libero130 --workdir runs/mint30m_130 --tokenizer runs/sdat_libero130`,
    then `mint eval libero --checkpoint runs/mint30m_130 --suite libero_90` (or any suite). Expected: not measured
    here."""
    base = mint30m_libero(data_root)
    data = data_presets.libero_130(data_root).replace(batch_size=128, image_size=(224, 224))
    return base.replace(name="mint30m_libero130", data=data)


def mint30m_oneshot(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-30M (language) on the paper's one-shot base set (`configs/data.py: libero_oneshot_base`): the baseline
    that the paper one-shot fine-tunes on one demonstration per transfer task.

    Run: `mint train policy --config mint30m_oneshot --workdir runs/mint30m_oneshot --tokenizer runs/sdat_oneshot`;
    one-shot fine-tuning on one demonstration of a transfer task (LIVING ROOM SCENE 1-3): list its demos' ids with
    `mint data inspect --dataset $MINT_DATA/libero_90_no_noops --episodes LIVING_ROOM_SCENE1_TASK`, then `mint train
    policy --config mint30m_oneshot --workdir runs/oneshot_ft --init-from runs/mint30m_oneshot --dataset
    $MINT_DATA/libero_90_no_noops --set 'data.datasets.0.include=^ID$' --steps 500` (that one episode alone).
    Expected: not measured here (the paper: limited transfer, Table "one-shot")."""
    base = mint30m_libero(data_root)
    data = data_presets.libero_oneshot_base(data_root).replace(batch_size=128, image_size=(224, 224))
    return base.replace(name="mint30m_oneshot", data=data, steps=30_000)


def mint30m_zero_oneshot(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-Zero-30M (no language) on the one-shot base set: at evaluation the intent token of one demonstration of
    the transfer task is injected (`--inject` in `mint eval mjx`, `--inject-demos` in `mint eval libero`).

    Run: `mint train policy --config mint30m_zero_oneshot --workdir runs/mint30m_zero_oneshot --tokenizer
    runs/sdat_oneshot`; then `mint eval libero --checkpoint runs/mint30m_zero_oneshot --suite libero_90 --task ...
    --inject-demos $MINT_DATA/libero_90_no_noops --out runs/oneshot_inject` (docs/design.md, one-shot transfer).
    Expected: not measured here (the paper: high one-shot transfer success)."""
    base = mint30m_oneshot(data_root)
    ctx = dataclasses.replace(base.policy.context, text="none")
    return base.replace(name="mint30m_zero_oneshot", policy=base.policy.replace(context=ctx))


def mint30m_zero_libero(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-Zero-30M: `mint30m_libero` without language (for one-shot intent injection).

    Run: `mint train policy --config mint30m_zero_libero --workdir runs/mint30m_zero --tokenizer runs/sdat_libero`.
    Expected: not measured here."""
    base = mint30m_libero(data_root)
    ctx = dataclasses.replace(base.policy.context, text="none")
    return base.replace(name="mint30m_zero_libero", policy=base.policy.replace(context=ctx))


def _dummy_policy(**kw) -> PolicyConfig:
    ctx = ContextConfig(
        image_size=(64, 64), patch=16, vision_width=32, text=kw.pop("text", "bytes"), max_text_len=96, state_dim=8
    )
    return PolicyConfig(
        context=ctx,
        width=64,
        depth=2,
        num_heads=4,
        head_dim=16,
        mlp_dim=128,
        conditioning="film",
        scales=(1, 2, 4),
        codebook_size=64,
        code_dim=8,
        **kw,
    )


def mint30m_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """Tiny twin for tests and laptops: width 64, 2 layers, 64^2 images, the LIBERO fixture, H = 8,
    tokenizer `sdat_dummy` (codebook 64 x 8, scales 1/2/4), batch 16, lr 1e-3 constant, 300 steps.

    Run: `mint train tokenizer --config sdat_dummy --workdir /tmp/sdat_dummy` then
    `mint train policy --config mint30m_dummy --workdir /tmp/mint30m_dummy --tokenizer /tmp/sdat_dummy`.
    Measured: see tests/test_policy_train.py (the overfitting check)."""
    data = data_presets.dummy(data_root).replace(batch_size=16)
    optim = OptimConfig(
        lr=1e-3,
        b1=0.9,
        b2=0.95,
        weight_decay=0.0,
        grad_clip=2.0,
        schedule="constant",
        model_ema=0.9,
        model_ema_warmup=True,
    )
    return PolicyTrainConfig(
        name="mint30m_dummy",
        policy=_dummy_policy(),
        data=data,
        optim=optim,
        tokenizer=None,
        steps=300,
        log_every=50,
        checkpoint_every=300,
        eval_every=0,
        eval_batch=32,
        augment=True,
    )


def mint30m_zero_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """`mint30m_dummy` without language (MINT-Zero). Run: `mint train policy --config mint30m_zero_dummy --workdir
    /tmp/mint30m_zero_dummy --tokenizer /tmp/sdat_dummy`."""
    return mint30m_dummy(data_root).replace(name="mint30m_zero_dummy", policy=_dummy_policy(text="none"))


def _sim_policy(
    width: int, depth: int, heads: int, mlp: int, codebook: int, code_dim: int, state_dim: int = 16
) -> PolicyConfig:
    # the instruction conditions through FiLM only (`text_tokens=False`): the context is one state token
    ctx = ContextConfig(vision="none", text="bytes", max_text_len=64, text_tokens=False, state_dim=state_dim)
    # no layer loop (`layer_unroll` = depth): the train step of `mint30m_sim` on a 2-core AMD EPYC (family 26 model 2)
    # 55-63 ms against 72-90 ms with the loop (XLA:CPU's loop copies its carries and stacks the layers' gradients by
    # dynamic-update-slice), the compile unchanged (8-9 s); 2026-12-24, `benchmarks/quickstart_stages.py`
    return PolicyConfig(
        context=ctx,
        width=width,
        depth=depth,
        num_heads=heads,
        head_dim=width // heads,
        mlp_dim=mlp,
        conditioning="film",
        scales=(1, 2, 4),
        codebook_size=codebook,
        code_dim=code_dim,
        start_token="cond",
        intent="hidden",
        layer_unroll=depth,
    )


def mint30m_sim(data_root: str | None = None, steps: int = 3000) -> PolicyTrainConfig:
    """The quickstart's policy: MINT-30M's architecture at width 128 / 4 layers (~1M parameters, to
    train on 2 CPU cores in minutes) on MJX demonstrations (`mint sim demos`), 16-D state + byte-level
    instruction, no cameras (`configs/data.py:sim`), SDAT `sdat_sim` (codebook 128 x 16, H = 8).
    Run: `mint train policy --config mint30m_sim --workdir runs/mint_sim --tokenizer runs/sdat_sim
    --dataset DEMOS_DIR`, then `mint eval mjx --checkpoint runs/mint_sim --out runs/eval`.
    Expected: `make quickstart` (120 demos per task; these 3,000 steps in 311 s at ≈ 680 frames/s on a 2-core
    AMD EPYC, 2026-12-22) measures and reports the MJX success rate over lift / place / push / stack (24
    episodes each): 82.3% (evaluation seed 1) and 85.4% (seed 2) on 2026-12-22; with 80 demos 77.1% / 82.3%
    (docs/results.md); the goal is 85% on two seeds. On a slower CPU (EPYC Zen 1, family 23 model 1, 2.0 GHz,
    2026-12-24) the same steps took 664 s (≈ 290 frames/s) and the run reached 75.0% / 85.4%: the pipeline repeats
    itself exactly on one machine, not across CPUs. With the demonstrations and the evaluation in MuJoCo C's physics
    (the CPU default since 2026-12-24, `sim/cphysics.py`; the gripper 3x stiffer): 670 s there, 75.0% / 67.7%.
    Without the layer loop (since 2026-12-24) and with the quickstart's tokenizer trained 4,000 steps, on a Zen 5 EPYC
    (family 26 model 2, 2.6 GHz): these steps in 216 s, 82.3% / 80.2% (2,000 tokenizer steps, with the loop: 327 s,
    77.1% / 75.0%). Since 2026-12-25 its state is not donated on a CPU (`train/common.py: donate_state`): these steps in
    225-237 s in the quickstart there (63-69 ms per step). The quickstart then refines this policy on recovery
    demonstrations from its own closed loop (`eval/recovery.py`, `--init-from`): see `quickstart/pipeline.py: DEFAULTS`
    for what that reached."""
    data = data_presets.sim(data_root).replace(batch_size=64)
    optim = OptimConfig(
        lr=1e-3,
        b1=0.9,
        b2=0.95,
        weight_decay=0.01,
        grad_clip=2.0,
        schedule="warmup_cosine",
        warmup_steps=50,
        warmup_start_factor=0.0,
        final_lr_factor=0.1,
        model_ema=0.99,
        model_ema_warmup=True,
    )
    return PolicyTrainConfig(
        name="mint30m_sim",
        policy=_sim_policy(128, 4, 4, 512, 128, 16),
        data=data,
        optim=optim,
        tokenizer=None,
        steps=steps,
        log_every=100,
        checkpoint_every=steps,
        keep_checkpoints=1,
        eval_every=0,
        eval_batch=128,
        augment=False,
    )


def mint30m_sim_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """`mint30m_sim` at test size (width 32, 1 layer, 20 steps; tests/test_quickstart.py). Run: `mint train policy
    --config mint30m_sim_dummy --workdir /tmp/sim_policy --tokenizer /tmp/sdat_sim_dummy --dataset demos/mint_sim`
    (tokenizer: `mint train tokenizer --config sdat_sim_dummy --workdir /tmp/sdat_sim_dummy --dataset
    demos/mint_sim`)."""
    return mint30m_sim(data_root, steps=20).replace(
        name="mint30m_sim_dummy", policy=_sim_policy(32, 1, 2, 64, 128, 16), eval_batch=32
    )


def mint30m_metaworld(data_root: str | None = None, steps: int = 5000) -> PolicyTrainConfig:
    """`mint30m_sim`'s architecture (width 128, 4 layers, FiLM on the byte-level instruction, one state token) on
    MetaWorld demonstrations (`configs/data.py:metaworld`): the 39-D state, no cameras, SDAT `sdat_metaworld`
    (codebook 256 x 32, H = 16, 4-D actions), batch 64, lr 1e-3 warmup-cosine, `steps` steps.
    Run: `mint train policy --config mint30m_metaworld --workdir runs/metaworld/policy --tokenizer
    runs/metaworld/sdat --dataset DEMOS_DIR`, then `mint eval metaworld --checkpoint runs/metaworld/policy --out DIR`.
    Measured (2-core AMD EPYC under load, 2026-12-23, MT50 x 50 expert demos): 5,000 steps in 1,968 s; held-out
    token accuracy 87 / 61 / 36% per scale; `mint eval metaworld --tasks mt50 --episodes 10`: Easy 55.4%, Medium
    3.6%, Hard 0%, Very Hard 0%, 14.7% over groups (the paper's image-based MINT-4B: 67.2%; docs/results.md)."""
    base = mint30m_sim(data_root, steps=steps)
    return base.replace(
        name="mint30m_metaworld",
        policy=_sim_policy(128, 4, 4, 512, 256, 32, state_dim=39),
        data=data_presets.metaworld(data_root).replace(batch_size=64),
    )


def mint30m_metaworld_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """`mint30m_metaworld` at test size (width 32, 1 layer, 10 steps, codebook 32 x 8 as `sdat_metaworld_dummy`;
    tests/test_metaworld.py). Run: `mint train policy --config mint30m_metaworld_dummy --workdir /tmp/mw_policy
    --tokenizer /tmp/sdat_metaworld_dummy --dataset runs/metaworld/demos` (tokenizer: `mint train tokenizer --config
    sdat_metaworld_dummy --workdir /tmp/sdat_metaworld_dummy --dataset runs/metaworld/demos`)."""
    base = mint30m_metaworld(data_root, steps=10)
    return base.replace(
        name="mint30m_metaworld_dummy",
        policy=_sim_policy(32, 1, 2, 64, 32, 8, state_dim=39),
        data=base.data.replace(batch_size=8, shuffle_buffer=256),
        eval_batch=16,
    )


# ------------------------------------------------------------------------------ MINT-4B
def mint4b_optim(steps: int) -> OptimConfig:
    """REF's 4B optimiser: AdamW lr 2.5e-4, betas (0.9, 0.95), wd 0.01, clip 1.0, 1000 warm-up steps, cosine
    to 2.5e-6 (final factor 0.01). No parameter EMA copy (13 GB of float32 at 4B; REF keeps none)."""
    return OptimConfig(
        lr=2.5e-4,
        b1=0.9,
        b2=0.95,
        weight_decay=0.01,
        grad_clip=1.0,
        schedule="warmup_cosine",
        warmup_steps=min(1000, steps // 10),
        warmup_start_factor=0.0,
        final_lr_factor=0.01,
        model_ema=0.0,
    )


def mint4b_policy(
    paligemma: str = "pi05", *, cameras=("primary", "wrist"), tokenizer_model: str | None = None, **kw
) -> PolicyConfig:
    """PaliGemma (SigLIP So400m/14 + Gemma-2B) + Gemma-300M expert, π0.5's prompt with the 256-bin state
    (state padded to 32, as openpi), up to 200 prompt tokens, SDAT codebook 512 x 32, scales 1/2/4,
    greedy decoding and codebook intent (REF's 4B), bf16 compute with float32 params."""
    text = "paligemma" if tokenizer_model else "bytes"
    ctx = ContextConfig(
        vision="paligemma",
        cameras=tuple(cameras),
        image_size=(224, 224),
        patch=14,
        text=text,
        text_encoder_path=tokenizer_model,
        max_text_len=200,
        state_dim=32,
        prompt_format="pi05",
    )
    return PolicyConfig(
        context=ctx,
        backbone="paligemma",
        paligemma=paligemma,
        expert="gemma_300m" if paligemma == "pi05" else "dummy",
        **{"scales": (1, 2, 4), "codebook_size": 512, "code_dim": 32, **kw},  # LIBERO's tokens unless given
        intent="codebook",
        start_token="learned",
        dtype="bfloat16",
    )


def _mint4b_run(name: str, data, steps: int = 100_000, **tokens) -> PolicyTrainConfig:
    """The full-size MINT-4B run on `data`: π0.5 init and PaliGemma's tokenizer from $MINT_WEIGHTS, FSDP over
    all local devices; `tokens`: another token layout than LIBERO's (e.g. `BRIDGE_TOKENS`)."""
    pol = mint4b_policy(tokenizer_model=_weights("paligemma_tokenizer.model"), **tokens)
    return PolicyTrainConfig(
        name=name,
        policy=pol,
        data=data,
        optim=mint4b_optim(steps),
        tokenizer=None,
        steps=steps,
        log_every=100,
        checkpoint_every=5_000,
        eval_every=5_000,
        eval_batch=64,
        augment=True,
        init_from_openpi=_weights("pi05_base"),
        fsdp=-1,
    )


def mint4b_bridge(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-4B pretraining on BridgeData V2 on the tokens of SDAT `sdat_bridge` (codebook 1024 x 64, scales
    1/2/3/4: `BRIDGE_TOKENS`).

    Run: `mint train tokenizer --config sdat_bridge --workdir runs/sdat_bridge`, then `mint train policy --config
    mint4b_bridge --workdir runs/mint4b_bridge --tokenizer runs/sdat_bridge --init-from-openpi
    $MINT_WEIGHTS/pi05_base` (PaliGemma's tokenizer at
    `$MINT_WEIGHTS/paligemma_tokenizer.model`). Batch 256, 100k steps. Hardware: a multi-GPU host or a pod
    (FSDP over `mint_jax/sharding.py`'s mesh; 3.2B params + AdamW = 36 GiB of float32 state before activations).
    Runtime (extrapolated from measured steps, not a measured run): this preset's train step on one H200
    (2026-12-19, `benchmarks/mint4b_scaling.py --sizes 1`) ran 38.5 samples/s at per-device batch 48 (MFU
    0.39) and 34.7 at 16 (MFU 0.35); 256 x 100k = 25.6M samples is then ~185 GPU-hours, ~23 h on 8 H200s if
    FSDP scales linearly (multi-GPU scaling not measured yet). Expected metric: not measured here (the paper
    pretrains on Bridge and reports downstream success, no loss target)."""
    data = data_presets.bridge(data_root).replace(batch_size=256, image_size=(224, 224))
    return _mint4b_run("mint4b_bridge", data, **BRIDGE_TOKENS)


def mint4b_libero(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-4B fine-tuning on the four LIBERO suites from π0.5 (REF's README run: 100k steps, batch 16 x 2
    GPUs = 32, from pi05_base). Run: `mint train policy --config mint4b_libero --workdir runs/mint4b_libero
    --tokenizer runs/sdat_libero --init-from-openpi $MINT_WEIGHTS/pi05_base`. Hardware: >= 2 x 80 GB GPUs.
    Expected: not measured here (the paper reports 98.7% average LIBERO success for MINT-4B)."""
    return _mint4b_run("mint4b_libero", data_presets.libero(data_root).replace(batch_size=32, image_size=(224, 224)))


def mint4b_libero_from_bridge(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-4B fine-tuned on the four LIBERO suites from a `mint4b_bridge` checkpoint (its architecture and token
    layout, `BRIDGE_TOKENS`, its frozen `sdat_bridge` tokenizer, LIBERO's own statistics), no openpi init.

    Run: `mint train policy --config mint4b_libero_from_bridge --workdir runs/mint4b_libero_ft --init-from
    runs/mint4b_bridge`, then `mint eval libero --checkpoint runs/mint4b_libero_ft`. 30k steps at batch 32 (the
    paper's LIBERO iteration count), `mint4b_optim`, fresh. Hardware: as `mint4b_libero` (>= 2 x 80 GB GPUs).
    Dummy twin: `mint4b_dummy` with `--dataset` and `--init-from`. Expected: not measured here."""
    data = data_presets.libero(data_root).replace(batch_size=32, image_size=(224, 224))
    return _mint4b_run("mint4b_libero_from_bridge", data, steps=30_000, **BRIDGE_TOKENS).replace(init_from_openpi=None)


def mint4b_dummy(data_root: str | None = None) -> PolicyTrainConfig:
    """MINT-4B at Gemma `dummy` widths (the π0.5 tiny fixture's sizes: SigLIP width 32 x 2 layers, Gemma 64 x 4
    layers for both experts, vocab 2048; byte-level prompt ids, π0.5's prompt format), the LIBERO fixture at
    224^2, H = 8 with `sdat_dummy` (codebook 64 x 8), batch 4, 20 steps; runs on CPU.
    Run: `mint train tokenizer --config sdat_dummy --workdir /tmp/sdat_dummy` then `mint train policy --config
    mint4b_dummy --workdir /tmp/mint4b_dummy --tokenizer /tmp/sdat_dummy [--init-from-openpi
    ../shared/fixtures/openpi_pi05_tiny/pi05_tiny_base]`. Expected: the loss falls (tests/test_mint4b_train.py).
    With `--fsdp` 2, 4 or 8 the state leaves of 32 KiB or more are split (`fsdp_min_size_mb`; the full
    presets' 4 MiB would split none: the largest leaf here is 512 KiB): the 13 largest weights and their two
    AdamW moments, 39 of the 141 state leaves (tests/fsdp_layout.py has the table)."""
    data = data_presets.dummy(data_root).replace(batch_size=4, image_size=(224, 224))
    pol = mint4b_policy("dummy").replace(codebook_size=64, code_dim=8, dtype="float32")
    pol = pol.replace(context=dataclasses.replace(pol.context, max_text_len=160, state_dim=8))
    optim = OptimConfig(lr=1e-3, b1=0.9, b2=0.95, weight_decay=0.0, grad_clip=1.0, schedule="constant", model_ema=0.0)
    return PolicyTrainConfig(
        name="mint4b_dummy",
        policy=pol,
        data=data,
        optim=optim,
        tokenizer=None,
        steps=20,
        log_every=5,
        checkpoint_every=20,
        eval_every=0,
        eval_batch=8,
        augment=False,
        fsdp_min_size_mb=1 / 32,
    )


PRESETS: dict[str, Callable[..., PolicyTrainConfig]] = {
    "mint4b_bridge": mint4b_bridge,
    "mint4b_libero": mint4b_libero,
    "mint4b_libero_from_bridge": mint4b_libero_from_bridge,
    "mint4b_dummy": mint4b_dummy,
    "mint30m_sim": mint30m_sim,
    "mint30m_sim_dummy": mint30m_sim_dummy,
    "mint30m_metaworld": mint30m_metaworld,
    "mint30m_metaworld_dummy": mint30m_metaworld_dummy,
    "mint30m_libero": mint30m_libero,
    "mint30m_libero_paper": mint30m_libero_paper,
    "mint30m_bridge": mint30m_bridge,
    "mint30m_libero_from_bridge": mint30m_libero_from_bridge,
    "mint30m_zero_libero": mint30m_zero_libero,
    "mint30m_libero130": mint30m_libero130,
    "mint30m_oneshot": mint30m_oneshot,
    "mint30m_zero_oneshot": mint30m_zero_oneshot,
    "mint30m_dummy": mint30m_dummy,
    "mint30m_zero_dummy": mint30m_zero_dummy,
}


def token_layout(pcfg: PolicyConfig) -> dict:
    """What the policy shares with its tokenizer (`configs/tokenizer.py: token_layout`)."""
    return {"scales": tuple(pcfg.scales), "codebook_size": pcfg.codebook_size, "code_dim": pcfg.code_dim}


def presets_fitting(layout: dict, horizon: int | None = None) -> list[str]:
    """The policy presets whose tokens have this layout (and whose data this horizon, when given)."""
    out = []
    for name in PRESETS:
        cfg = get_preset(name)
        if token_layout(cfg.policy) == layout and horizon in (None, cfg.data.horizon):
            out.append(name)
    return out


def get_preset(name: str, *, data_root: str | None = None) -> PolicyTrainConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown policy preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    return PRESETS[name](data_root)
