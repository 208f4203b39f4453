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

import os
from collections.abc import Callable

from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.errors import ConfigError

LIBERO_SUITES = ("libero_10_no_noops", "libero_spatial_no_noops", "libero_object_no_noops", "libero_goal_no_noops")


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
    "sim": sim,
    "metaworld": metaworld,
    "dummy": dummy,
}


def get_preset(name: str, **kw) -> DataConfig:
    if name not in PRESETS:
        raise ConfigError(f"unknown data preset '{name}' (known: {', '.join(sorted(PRESETS))})")
    return PRESETS[name](**kw)
