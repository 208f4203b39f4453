"""Data presets: `DataConfig`s for the datasets MINT trains on, each with a tiny `dummy` twin.

Paths are relative to a data root (`$MINT_DATA`, default `~/tensorflow_datasets`), never absolute
cluster paths. Use:

    from mint_jax.configs.data import get_preset
    cfg = get_preset("libero", data_root="/data/rlds")           # DataConfig
    loader = mint_jax.data.Loader(cfg)

Before training, compute statistics once per dataset and point `norm_stats` at them:

    mint data stats --dataset $MINT_DATA/libero_10_no_noops --dataset $MINT_DATA/libero_spatial_no_noops \
        --dataset $MINT_DATA/libero_object_no_noops --dataset $MINT_DATA/libero_goal_no_noops \
        --out $MINT_DATA/norm_stats/libero.json
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable

from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.errors import ConfigError

LIBERO_SUITES = ("libero_10_no_noops", "libero_spatial_no_noops", "libero_object_no_noops", "libero_goal_no_noops")
LIBERO_SUITE_NAMES = ("spatial", "object", "goal", "10", "90")


def _root(data_root: str | None) -> str:
    return os.path.expanduser(data_root or os.environ.get("MINT_DATA", "~/tensorflow_datasets"))


def bridge(data_root: str | None = None) -> DataConfig:
    """BridgeData V2 (`bridge_dataset` 1.0.0, a.k.a. OpenVLA `bridge_orig`), MINT-4B pretraining.

    H=16 (paper, Table of hyper-parameters), quantile normalisation, primary + wrist views at 224².
    Size: ~60k training episodes, ~2.3M frames per epoch (mean episode length 37.6). Loader speed
    per host: measure with `benchmarks/data_throughput.py` on your machine.
    """
    r = _root(data_root)
    return DataConfig(
        datasets=(DatasetSpec(f"{r}/bridge_dataset", split="train", norm_stats=f"{r}/norm_stats/bridge.json"),),
        horizon=16,
        batch_size=256,
        cameras=("primary", "wrist"),
        short_episodes="pad",
    )


def libero(data_root: str | None = None) -> DataConfig:
    """The four LIBERO suites (OpenVLA re-rendered `*_no_noops`) mixed into one set, as the paper
    trains one policy jointly on all (~270k samples, 30k iterations, LIBERO H=16)."""
    r = _root(data_root)
    return DataConfig(
        datasets=tuple(DatasetSpec(f"{r}/{s}", norm_stats=f"{r}/norm_stats/libero.json") for s in LIBERO_SUITES),
        horizon=16,
        batch_size=64,
        cameras=("primary", "wrist"),
    )


def sim(data_root: str | None = None) -> DataConfig:
    """Demonstrations from `mint sim demos` (`$MINT_DATA/mint_sim` by default): the 16-D sim state,
    language, no cameras (the quickstart's data), chunks of H = 8 (`sdat_sim`). Episodes end just
    after success, so short ones are 'hold'-padded like any other chunk past an episode's end."""
    r = _root(data_root)
    return DataConfig(
        datasets=(DatasetSpec(f"{r}/mint_sim"),),
        horizon=8,
        batch_size=64,
        cameras=(),
        short_episodes="pad",
        shuffle_buffer=20_000,
        parallel_reads=4,
    )


def metaworld(data_root: str | None = None) -> DataConfig:
    """MetaWorld expert demonstrations from `mint sim demos --env metaworld` (`$MINT_DATA/metaworld` by default):
    the 39-D state, the task name as the instruction, no cameras, 4-D actions (layout `metaworld`), chunks of
    H = 16 (the paper's MetaWorld horizon). Episodes end a few steps after success: short ones are padded.
    State quantile ranges under 1 cm are widened (`state_min_range`): single-object tasks leave the second
    object's 7 dims at a constant, whose physics noise would otherwise fill [-1, 1]."""
    r = _root(data_root)
    return DataConfig(
        datasets=(DatasetSpec(f"{r}/metaworld"),),
        horizon=16,
        batch_size=64,
        cameras=(),
        short_episodes="pad",
        state_min_range=0.01,
        shuffle_buffer=20_000,
        parallel_reads=4,
    )


# LIBERO-90 in the OpenVLA layout (`libero_90_no_noops`: the same RLDS builder, moojink/rlds_dataset_builder, run on
# LIBERO's libero_90 demos; OpenVLA's release has the four suites only). Each episode keeps its source demo file in
# `episode_metadata/file_path`, e.g. `.../KITCHEN_SCENE3_turn_on_the_stove_demo.hdf5`: scene and task.
LIBERO_90 = "libero_90_no_noops"
# The paper's one-shot transfer split: LIBERO-90 without the LIVING ROOM SCENE 1-3 tasks, held out for evaluation.
ONE_SHOT_HELD_OUT = r"LIVING_ROOM_SCENE[123]_"


def _libero_specs(r: str, suites, **kw) -> tuple[DatasetSpec, ...]:
    return tuple(DatasetSpec(f"{r}/{s}", **kw) for s in suites)


def libero_suite(suite: str, data_root: str | None = None) -> DataConfig:
    """One LIBERO suite (`spatial`, `object`, `goal`, `10` or `90`), primary + wrist at 224^2, H = 16; statistics
    computed at the start of a run over the suite (or `--norm-stats FILE`)."""
    name = LIBERO_90 if suite == "90" else f"libero_{suite}_no_noops"
    return libero(data_root).replace(datasets=_libero_specs(_root(data_root), (name,)))


def libero_130(data_root: str | None = None) -> DataConfig:
    """LIBERO-130: the four suites and LIBERO-90 (130 tasks), the mixture the authors' released MINT models
    (`*-libero-130`) were trained on; statistics computed at the start over all five (or `--norm-stats FILE`)."""
    r = _root(data_root)
    return libero(data_root).replace(datasets=_libero_specs(r, (*LIBERO_SUITES, LIBERO_90)))


def libero_oneshot_base(data_root: str | None = None) -> DataConfig:
    """The paper's one-shot base set (Sec. "One-Shot Transfer"): LIBERO-90 without LIVING ROOM SCENE 1-3 (an episode
    filter on the demo file name, `data/episode_filter.py`); MINT-30M and MINT-Zero-30M train on it, the held-out
    scenes' tasks are the transfer tasks. Statistics: computed at the start over the kept episodes."""
    specs = _libero_specs(_root(data_root), (LIBERO_90,), exclude=(ONE_SHOT_HELD_OUT,))
    return libero(data_root).replace(datasets=specs)


def libero_actions(data_root: str | None = None) -> DataConfig:
    """LIBERO, actions only: the SDAT tokenizer's training stream (no image decoding)."""
    return libero(data_root).replace(actions_only=True, batch_size=256)


def dummy(data_root: str | None = None) -> DataConfig:
    """Tiny twin used by tests: the shared LIBERO fixture, H=8, batch 4, 64² images.

    `data_root` defaults to `$MINT_FIXTURES/rlds` (or ../shared/fixtures/rlds).
    """
    r = data_root or os.path.join(os.environ.get("MINT_FIXTURES", "../shared/fixtures"), "rlds")
    return DataConfig(
        datasets=(DatasetSpec(f"{r}/libero_10_no_noops"),),
        horizon=8,
        batch_size=4,
        image_size=(64, 64),
        shuffle_buffer=64,
    )


PRESETS: dict[str, Callable[..., DataConfig]] = {
    "bridge": bridge,
    "libero": libero,
    "libero_actions": libero_actions,
    **{f"libero_{x}": functools.partial(libero_suite, x) for x in LIBERO_SUITE_NAMES},
    "libero_130": libero_130,
    "libero_oneshot_base": libero_oneshot_base,
    "sim": sim,
    "metaworld": metaworld,
    "dummy": dummy,
}


def get_preset(name: str, **kw) -> DataConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown data preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    return PRESETS[name](**kw)
