"""SDAT tokenizer presets: one `TokenizerTrainConfig` per benchmark of the paper, plus `sdat_dummy`.

    mint train tokenizer --config sdat_libero --workdir runs/sdat_libero
    mint train tokenizer --config sdat_dummy --workdir /tmp/sdat_dummy   # ~1 min on 2 CPU cores (fixture)

    from mint_jax.configs.tokenizer import get_preset
    cfg = get_preset("sdat_bridge", data_root="/data/rlds", recipe="reference")

Architecture: the paper's table (codebook size, code dim, horizon, scales per benchmark); every other
field is the released model's (ch 48, ch_mult (2, 4, 8), 2 res blocks, dropout 0.1, patchwise
branches with d_embed 8, cosine nearest neighbour, one phi per scale with rho 0.5, beta 0.25, the
released trainer's loss weights). The last scale must equal the latent length H / 2^(levels-1), so
CALVIN (H = 32, last scale 4) uses four levels, ch_mult (1, 2, 4, 8): our choice, the paper does not
give CALVIN's encoder. mint's canonical actions have the gripper in [0, 1] (1 = open), so every
preset uses `ActionLayout.single_arm(gripper_threshold=0.5, gripper_values=(0, 1))`.

Recipes (`recipe=`, CLI `--recipe`):

* 'paper' (default): the paper's training table for SDAT on every benchmark: AdamW, batch 1024,
  lr 3e-5, betas (0.9, 0.95), weight decay 0.01, EMA ratio 0.99, and the paper's EMA codebook
  (`codebook_mode='paper'`, decay 0.99, Laplace smoothing). The paper states no schedule and no
  gradient clipping, so the rate is constant and gradients are not clipped. "EMA ratio" is read as
  both the codebook decay and the model-EMA decay (the release keeps a 0.99 model EMA).
* 'reference': the released trainer (SDAT/configs/train.yaml, as summarised in the project's notes;
  the file itself is not in our fixtures): lr 3e-4, weight decay 0.005, grad
  clip 10, linear warmup from 0.005 lr over one epoch then cosine to 0.3 lr at the last step, model
  EMA min(0.99, (g//2+1)/(g//2+10)), codebook learned by gradient (`codebook_mode='reference'`).
  betas (0.9, 0.95) and batch 1024 are kept from the paper (not checked against train.yaml here).

Training length: neither the paper nor the release fixes SDAT's iteration count in what we have, so
`steps` are our choice (about 75 epochs of LIBERO at batch 1024); one-epoch warmups are estimated
from the dataset sizes given in each docstring. Nothing of the full presets was run here: their
expected numbers are "not measured here".

Datasets: `data_root` (default `$MINT_DATA`, else `~/tensorflow_datasets`) as in `configs/data.py`;
`--dataset DIR` (repeatable) replaces a preset's datasets (statistics are then computed at start over
all of them together, unless `--norm-stats FILE`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

from mint_jax.configs import data as data_presets
from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.errors import ConfigError
from mint_jax.tokenizer.config import ActionLayout, SDATConfig
from mint_jax.train.config import OptimConfig, TokenizerTrainConfig

LAYOUT = ActionLayout.single_arm(gripper_threshold=0.5, gripper_values=(0.0, 1.0))
BATCH = 1024


def paper_optim() -> OptimConfig:
    """The paper's SDAT table (all benchmarks)."""
    return OptimConfig(
        lr=3e-5,
        b1=0.9,
        b2=0.95,
        weight_decay=0.01,
        grad_clip=0.0,
        schedule="constant",
        model_ema=0.99,
        model_ema_warmup=True,
    )


def reference_optim(warmup_steps: int) -> OptimConfig:
    """The released trainer; `warmup_steps` = one epoch of the data at the batch size."""
    return OptimConfig(
        lr=3e-4,
        b1=0.9,
        b2=0.95,
        weight_decay=0.005,
        grad_clip=10.0,
        schedule="warmup_cosine",
        warmup_steps=warmup_steps,
        warmup_start_factor=0.005,
        final_lr_factor=0.3,
        model_ema=0.99,
        model_ema_warmup=True,
    )


def _sdat(recipe: str, **kw) -> SDATConfig:
    return SDATConfig(layout=LAYOUT, codebook_mode="paper" if recipe == "paper" else "reference", **kw)


def _optim(recipe: str, epoch_steps: int) -> OptimConfig:
    if recipe == "paper":
        return paper_optim()
    if recipe == "reference":
        return reference_optim(epoch_steps)
    raise ConfigError(f"unknown recipe '{recipe}' (known: paper, reference)")


def _actions(d: DataConfig, horizon: int) -> DataConfig:
    return d.replace(actions_only=True, horizon=horizon, batch_size=BATCH)


def _root(data_root: str | None) -> str:
    return os.path.expanduser(data_root or os.environ.get("MINT_DATA", "~/tensorflow_datasets"))


def sdat_libero(data_root: str | None = None, recipe: str = "paper") -> TokenizerTrainConfig:
    """LIBERO (the four `*_no_noops` suites mixed, ~270k chunks): codebook 512 x 32, H = 16, scales [1, 2, 4].

    Run: `mint train tokenizer --config sdat_libero --workdir runs/sdat_libero` (statistics from
    `$MINT_DATA/norm_stats/libero.json`, see configs/data.py). One epoch is ~264 steps at batch 1024;
    20k steps. Expected result: not measured here (the paper reports policy success rates, not
    tokenizer reconstruction numbers)."""
    return TokenizerTrainConfig(
        name="sdat_libero",
        recipe=recipe,
        sdat=_sdat(recipe, horizon=16, codebook_size=512, code_dim=32, scales=(1, 2, 4)),
        data=_actions(data_presets.libero(data_root), 16),
        optim=_optim(recipe, 264),
        steps=20_000,
        log_every=100,
        checkpoint_every=2_000,
        keep_checkpoints=3,
        eval_chunks=4096,
    )


def sdat_libero130(data_root: str | None = None, recipe: str = "paper") -> TokenizerTrainConfig:
    """`sdat_libero` on LIBERO-130 (the four suites + LIBERO-90, `configs/data.py: libero_130`), the tokenizer of the
    authors' `*-libero-130` releases. Run: `mint train tokenizer --config sdat_libero130 --workdir
    runs/sdat_libero130`. Expected: not measured here."""
    base = sdat_libero(data_root, recipe)
    return base.replace(name="sdat_libero130", data=_actions(data_presets.libero_130(data_root), 16))


def sdat_libero_oneshot(data_root: str | None = None, recipe: str = "paper") -> TokenizerTrainConfig:
    """`sdat_libero` on the one-shot base set (LIBERO-90 without LIVING ROOM SCENE 1-3: the transfer tasks stay
    unseen by the tokenizer too). Run: `mint train tokenizer --config sdat_libero_oneshot --workdir
    runs/sdat_oneshot`. Expected: not measured here."""
    base = sdat_libero(data_root, recipe)
    return base.replace(name="sdat_libero_oneshot", data=_actions(data_presets.libero_oneshot_base(data_root), 16))


def sdat_calvin(data_root: str | None = None, recipe: str = "paper") -> TokenizerTrainConfig:
    """CALVIN ABC (splits A-C, ~24k demonstrations of <= 64 steps): codebook 512 x 32, H = 32,
    scales [1, 2, 3, 4], encoder levels ch_mult (1, 2, 4, 8) so that 32 / 2^3 = 4 latent frames.

    The data layer has no CALVIN layout yet: convert CALVIN to RLDS in the bridge/libero layout and
    pass `--dataset DIR` (the default path `$MINT_DATA/calvin_abc` is a placeholder). Warmup: ~1,000
    steps (an estimate: ~1M chunks per epoch). Expected result: not measured here."""
    return TokenizerTrainConfig(
        name="sdat_calvin",
        recipe=recipe,
        sdat=_sdat(recipe, horizon=32, ch_mult=(1, 2, 4, 8), codebook_size=512, code_dim=32, scales=(1, 2, 3, 4)),
        data=DataConfig(
            datasets=(DatasetSpec(f"{_root(data_root)}/calvin_abc"),),
            horizon=32,
            batch_size=BATCH,
            actions_only=True,
            short_episodes="pad",
        ),
        optim=_optim(recipe, 1_000),
        steps=20_000,
        log_every=100,
        checkpoint_every=2_000,
        keep_checkpoints=3,
        eval_chunks=4096,
    )


def cpu_optim() -> OptimConfig:
    """The small CPU presets' optimizer ('custom' recipe): lr 2e-3, 20 warm-up steps, cosine to 0.1x."""
    return OptimConfig(
        lr=2e-3,
        b1=0.9,
        b2=0.95,
        weight_decay=0.005,
        grad_clip=10.0,
        schedule="warmup_cosine",
        warmup_steps=20,
        final_lr_factor=0.1,
    )


def _cpu_run(name, recipe, sdat, data, optim, steps: int, eval_chunks: int) -> TokenizerTrainConfig:
    """A small CPU preset's run: one checkpoint at the end, a log line every 100 steps."""
    return TokenizerTrainConfig(
        name=name,
        recipe=recipe,
        sdat=sdat,
        data=data,
        optim=optim,
        steps=steps,
        log_every=100,
        checkpoint_every=steps,
        keep_checkpoints=1,
        eval_chunks=eval_chunks,
    )


# MetaWorld's 4-D action [dx, dy, dz, g]: its gripper dim is MetaWorld's grab effort, a finger position target
# the experts set to -1, 0, 0.6-0.9 or 1 (canonical g = (1 - effort) / 2 in [0, 1], 1 = open), not a binary command:
# a 2-class head would turn pick-place's "0 = half open while approaching" into "closed". So both groups are
# continuous (no gripper branch), and the spectral term covers the xyz dims only.
METAWORLD_LAYOUT = ActionLayout(groups=(("pos", (0, 1, 2)), ("gripper", (3,))), grippers=())


def sdat_metaworld(data_root: str | None = None, recipe: str = "custom", steps: int = 2000) -> TokenizerTrainConfig:
    """MetaWorld MT50 from `mint sim demos --env metaworld` (`configs/data.py:metaworld`): the paper's MetaWorld
    table where it fits a 2-core CPU (codebook 256 x 32, H = 16, scales [1, 2, 4]), `sdat_sim`'s small encoder
    (ch 24, one res block; ch_mult (1, 2, 4) so that 16 / 2^2 = 4 latent frames), dead-code restarts, plain
    Xavier init, no L1 (L2 + DCT on xyz), `METAWORLD_LAYOUT` (4 continuous dims in 2 groups), batch 128,
    `steps` steps of the 'custom' recipe (lr 2e-3 warmup-cosine). 'paper' / 'reference' switch the optimizer
    to the paper's table / the release (batch 1024 and lr 3e-5 are far too slow for a CPU).
    Run: `mint train tokenizer --config sdat_metaworld --workdir runs/metaworld/sdat --dataset DEMOS_DIR`.
    Measured (2-core AMD EPYC under load, 2026-12-23, MT50 x 50 expert demos, with
    XLA_FLAGS=--xla_cpu_use_fusion_emitters=false): 2,000 steps in 1,622 s; per-scale MSE (normalised)
    0.060 / 0.020 / 0.0079; codebook usage 17 / 64 / 98% per scale (docs/results.md)."""
    sdat = SDATConfig(
        horizon=16,
        layout=METAWORLD_LAYOUT,
        ch=24,
        ch_mult=(1, 2, 4),
        num_res_blocks=1,
        codebook_size=256,
        code_dim=32,
        scales=(1, 2, 4),
        codebook_mode="paper",
        dead_code_threshold=1.0,
        branch_weights=(0.0, 0.0),
        init_gain=1.0,
        dct_channels=(0, 1, 2),
    )
    optim = cpu_optim() if recipe == "custom" else _optim(recipe, 300)
    data = data_presets.metaworld(data_root).replace(actions_only=True, batch_size=128)
    return _cpu_run("sdat_metaworld", recipe, sdat, data, optim, steps, eval_chunks=1024)


def sdat_metaworld_dummy(data_root: str | None = None, recipe: str = "custom") -> TokenizerTrainConfig:
    """`sdat_metaworld` at test size: ch 16, codebook 32 x 8, batch 16, 10 steps (tests/test_metaworld.py)."""
    base = sdat_metaworld(data_root, recipe, steps=10)
    sdat = dataclasses.replace(base.sdat, ch=16, codebook_size=32, code_dim=8)
    return base.replace(
        name="sdat_metaworld_dummy",
        sdat=sdat,
        data=base.data.replace(batch_size=16, shuffle_buffer=256),
        eval_chunks=32,
    )


def sdat_bridge(data_root: str | None = None, recipe: str = "paper") -> TokenizerTrainConfig:
    """BridgeData V2 (`bridge_dataset` 1.0.0, ~2.3M chunks per epoch): codebook 1024 x 64, H = 16,
    scales [1, 2, 3, 4].

    Run: `mint train tokenizer --config sdat_bridge --workdir runs/sdat_bridge` (statistics from
    `$MINT_DATA/norm_stats/bridge.json`). One epoch is ~2,250 steps at batch 1024; 50k steps. Hardware: one
    GPU. Runtime (an estimate, not a measured run): the forward round trip runs ~400K chunks/s at batch 1,024
    on an H100 (`benchmarks/tokenizer_throughput.py`), so a train step is ~8 ms of compute and 50k steps
    ~7 min; the actions-only input pipeline (51M chunks) bounds it instead. Expected result: not measured."""
    return TokenizerTrainConfig(
        name="sdat_bridge",
        recipe=recipe,
        sdat=_sdat(recipe, horizon=16, codebook_size=1024, code_dim=64, scales=(1, 2, 3, 4)),
        data=_actions(data_presets.bridge(data_root), 16),
        optim=_optim(recipe, 2_250),
        steps=50_000,
        log_every=100,
        checkpoint_every=5_000,
        keep_checkpoints=3,
        eval_chunks=4096,
    )


def sdat_dummy(data_root: str | None = None, recipe: str = "custom") -> TokenizerTrainConfig:
    """Tiny twin for tests and laptops: the LIBERO fixture (6 episodes, 181 chunks), H = 8, scales
    [1, 2, 4], ch 24, ch_mult (1, 2), one res block, codebook 64 x 8, batch 32, 200 steps.

    `data_root` defaults to `$MINT_FIXTURES/rlds` (else ../shared/fixtures/rlds).
    Run: `mint train tokenizer --config sdat_dummy --workdir /tmp/sdat_dummy` (about a minute on 2
    CPU cores, most of it compilation).
    Recipe 'custom' (default): the paper's EMA codebook (as the full presets) with the reference
    schedule shape at lr 2e-3 and a 5-step warmup, so that a couple of hundred steps visibly train.
    'paper' / 'reference' switch the codebook mode and optimizer as for the full presets (their rates
    are too low to learn much in 200 steps).
    Measured on the fixture (2 CPU cores, jax 0.10.2, seed 0): the logged total loss stays near 2.0
    for ~70 steps (the released init is small), then falls: 2.01 over steps 1-20, 1.25 over steps
    181-200; partial-reconstruction MSE on 128 fixture chunks (model-EMA params) 0.333 / 0.275 /
    0.273 for x̂_1 / x̂_2 / x̂_3. ~36 s of which ~25 s compile, then ~750 chunks/s.
    tests/test_tokenizer_train.py checks the fall and the per-scale order."""
    r = data_root or os.path.join(os.environ.get("MINT_FIXTURES", "../shared/fixtures"), "rlds")
    sdat = SDATConfig(
        horizon=8,
        layout=LAYOUT,
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        codebook_size=64,
        code_dim=8,
        scales=(1, 2, 4),
        codebook_mode="reference" if recipe == "reference" else "paper",
    )
    if recipe == "custom":
        optim = OptimConfig(
            lr=2e-3,
            b1=0.9,
            b2=0.95,
            weight_decay=0.005,
            grad_clip=10.0,
            schedule="warmup_cosine",
            warmup_steps=5,
            final_lr_factor=0.3,
        )
    else:
        optim = _optim(recipe, 6)
    data = DataConfig(
        datasets=(DatasetSpec(f"{r}/libero_10_no_noops"),),
        horizon=8,
        batch_size=32,
        actions_only=True,
        shuffle_buffer=256,
        parallel_reads=2,
    )
    return TokenizerTrainConfig(
        name="sdat_dummy",
        recipe=recipe,
        sdat=sdat,
        data=data,
        optim=optim,
        steps=200,
        log_every=10,
        checkpoint_every=100,
        keep_checkpoints=2,
        eval_chunks=128,
    )


def sdat_sim(data_root: str | None = None, recipe: str = "custom", steps: int = 2000) -> TokenizerTrainConfig:
    """The quickstart's tokenizer: MJX demonstrations from `mint sim demos` (`configs/data.py:sim`),
    H = 8, scales [1, 2, 4], ch 24, ch_mult (1, 2), one res block, codebook 128 x 16 (EMA, dead codes
    restarted), L2 + DCT + gripper CE (weight 0.05, no L1), batch 64, `steps` steps with the 'custom'
    recipe of `sdat_dummy`.
    Why these (2-core CPU, 40 demos per default task, all at the same wall-clock budget):
      H = 16 / ch_mult (1, 2, 4), batch 128, 800 steps: 26 of 128 codes used, MSE 0.095 / 0.056 / 0.054
      (x̂_1 / x̂_2 / x̂_3, normalised); the quickstart policy on it reached 3% success.
      + dead-code restart (codes whose EMA count < 1 move onto batch queries): 104 codes in use.
      H = 8 (4 latent steps for 8 actions instead of 16) and batch 64 for 4,000 steps (≈1,150 chunks/s):
      MSE 0.074 / 0.034 / 0.027 (0.055 / 0.032 / 0.025 in the measured quickstart, 7.3% success),
      but the lateral (y) action was not encoded at all (variance explained x 0.72, y -0.03, z 0.95).
      No L1 term on the continuous groups (`branch_weights` pos 0, rot 0, gripper CE 1; L2 + DCT
      remain) and plain Xavier conv init (`init_gain=1.0`, the release uses 0.1). y is ~0 in 42% of
      the steps (cubes on the arm's line): L1's optimum is the median, which pins a mostly-zero dim
      at 0, and the small init keeps the net there. Variance explained
      (x / y / z) on all 10.6k chunks after 1,500 steps: release loss + init 0.21 / 0.00 / 0.93;
      init 1.0 only 0.84 / 0.00 / 0.97; no L1 only 0.52 / 0.87 / 0.94; both 0.89 / 0.94 / 0.97 (these
      runs set `w_l1=0`, which also drops the gripper CE: its quickstart had the gripper stuck at
      'closed', 21.9% success). With the gripper CE at weight 1 (4,000 steps): MSE 0.041 / 0.013 / 0.0064,
      explained 0.88 / 0.92 / 0.97; the expert's own chunks through it (`mint eval mjx --actor
      expert_sdat`) succeeded 43.8% of the time (32 episodes; the expert alone 93.8%), the policy
      47.9%. The CE's gradient crowded out the continuous fit: at 1,500 steps x was 0.33 explained at
      weight 1, 0.78 at 0.2. Gripper CE weight 0.05 (this recipe; all 10.6k chunks, 4,000 steps):
      pos MSE 0.060 / 0.017 / 0.0063, explained 0.95 / 0.97 / 0.99, gripper accuracy 1.0 at the last scale; the
      expert-through-SDAT oracle 75.0% (48 episodes) on one run, 94.8% (96 episodes; the expert
      alone 99.0%) on the quickstart's own, whose policy reached 66.7%.
      tests/test_sdat_sim_recipe.py checks the loss wiring and `init_gain`.
      The quickstart now trains it for 2,000 steps on 80 demos per task (2026-12-20): MSE 0.035 / 0.013 /
      0.0055, explained 0.93 / 0.94 / 0.97, in 137 s; the time went to the policy (docs/results.md).
    The quickstart trains it 4,000 steps since 2026-12-24 (Zen 5 EPYC, 120 demos per task, MuJoCo C physics): MSE
      0.031 / 0.0077 / 0.0034, explained 0.98 / 0.95 / 0.99, in 184 s (2,000 steps: 0.036 / 0.010 / 0.0053 in 125 s;
      6,000: 0.028 / 0.0065 / 0.0023 in 255 s); the expert's chunks through it succeed 92.7% (2,000 steps: 91.7%;
      6,000: 96.9%; the expert alone 95.8%: the finer tokenizer stops losing push episodes), its policy 82.3% /
      80.2% on two evaluation seeds (2,000: 77.1% / 75.0%; 6,000: 72.9% / 81.2%).
    Run: `mint train tokenizer --config sdat_sim --workdir runs/sdat_sim --dataset DEMOS_DIR`.
    Expected: ≈ 0.0055 MSE at the last scale, pos dims ≳ 0.93 explained, after ≈ 2.5 minutes on
    2 CPU cores (4,000 steps: ≈ 0.0025 and ≳ 0.95 in ≈ 4 minutes)."""
    sdat = SDATConfig(
        horizon=8,
        layout=LAYOUT,
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        codebook_size=128,
        code_dim=16,
        scales=(1, 2, 4),
        codebook_mode="paper",
        dead_code_threshold=1.0,
        branch_weights=(0.0, 0.0, 0.05),
        init_gain=1.0,
    )
    optim = cpu_optim()
    data = data_presets.sim(data_root).replace(actions_only=True, batch_size=64)
    return _cpu_run("sdat_sim", recipe, sdat, data, optim, steps, eval_chunks=512)


def sdat_sim_dummy(data_root: str | None = None, recipe: str = "custom") -> TokenizerTrainConfig:
    """`sdat_sim` at test size: 20 steps (tests/test_quickstart.py)."""
    return sdat_sim(data_root, recipe, steps=20).replace(name="sdat_sim_dummy", eval_chunks=64)


PRESETS: dict[str, Callable[..., TokenizerTrainConfig]] = {
    "sdat_libero": sdat_libero,
    "sdat_libero130": sdat_libero130,
    "sdat_libero_oneshot": sdat_libero_oneshot,
    "sdat_calvin": sdat_calvin,
    "sdat_metaworld": sdat_metaworld,
    "sdat_metaworld_dummy": sdat_metaworld_dummy,
    "sdat_bridge": sdat_bridge,
    "sdat_dummy": sdat_dummy,
    "sdat_sim": sdat_sim,
    "sdat_sim_dummy": sdat_sim_dummy,
}


def token_layout(sdat: SDATConfig) -> dict:
    """What a policy must share with its tokenizer (`policy/frozen_tokenizer.check_tokenizer`)."""
    return {"scales": tuple(sdat.scales), "codebook_size": sdat.codebook_size, "code_dim": sdat.code_dim}


def presets_fitting(layout: dict, horizon: int | None = None) -> list[str]:
    """The tokenizer presets with this token layout (and horizon, when given)."""
    out = []
    for name in PRESETS:
        sdat = get_preset(name).sdat
        if token_layout(sdat) == layout and horizon in (None, sdat.horizon):
            out.append(name)
    return out


def get_preset(name: str, *, data_root: str | None = None, recipe: str | None = None) -> TokenizerTrainConfig:
    """A preset by name; `recipe` ('paper' | 'reference', 'custom' for sdat_dummy) overrides its default."""
    if name not in PRESETS:
        raise ConfigError(f"unknown tokenizer preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    kw = {"data_root": data_root}
    if recipe is not None:
        kw["recipe"] = recipe
    return PRESETS[name](**kw)
