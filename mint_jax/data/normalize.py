"""Normalisation statistics (openpi's `norm_stats.json` layout) and the normalisation modes.

Statistics are per dimension over all frames: mean, std (population), q01, q99 of `state` and
`actions` (canonical actions, see `standardize.py`). The file layout is exactly openpi's:

    {"norm_stats": {"actions": {"mean": [...], "std": [...], "q01": [...], "q99": [...]},
                    "state":   {...}},
     "metadata": {...}}        # ours; openpi's loader ignores extra top-level keys

Modes (formulas are openpi's, so values match its `Normalize`/`Unnormalize` bit for bit in fp64):
    none       x
    mean_std   (x - mean) / (std + 1e-6)
    quantile   (x - q01) / (q99 - q01 + 1e-6) * 2 - 1      (optionally clipped to [-1, 1])
Binary gripper dims (`binary_dims`) are never normalised.

`Normalizer` bundles what a checkpoint records (statistics, mode, clip flag) with the action's binary
dims: `Normalizer.from_asset(assets["norm_stats"])` maps state and actions between dataset units and
model units, for the policy's API, the MJX evaluator (`xp=jnp`, inside jit) and a policy server.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib

import numpy as np

from mint_jax.data.standardize import GRIPPER_DIMS, gripper_dims
from mint_jax.errors import DataError
from mint_jax.files import atomic_write_text

MODES = ("none", "mean_std", "quantile")
EPS = 1e-6


@dataclasses.dataclass(frozen=True)
class Stats:
    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray

    @staticmethod
    def of(x: np.ndarray, min_range: float = 0.0) -> Stats:
        """Statistics of frames `x` [N, D] (fp64 accumulation). `min_range` > 0 widens any q01..q99 range
        narrower than it to that width about its midpoint: a dimension that is constant up to physics
        noise (a resting cube's height varies by 0.6 mm in the sim's demonstrations) would otherwise
        have that noise stretched over the whole [-1, 1] input range."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"need frames [N, D] with N > 0, got shape {x.shape}")
        q01, q99 = np.quantile(x, 0.01, axis=0), np.quantile(x, 0.99, axis=0)
        narrow = (q99 - q01) < min_range
        mid = (q01 + q99) / 2
        q01, q99 = np.where(narrow, mid - min_range / 2, q01), np.where(narrow, mid + min_range / 2, q99)
        return Stats(x.mean(0), x.std(0), q01, q99)

    def to_json(self) -> dict:
        return {k: [float(v) for v in getattr(self, k)] for k in ("mean", "std", "q01", "q99")}

    @staticmethod
    def from_json(d: dict, where: str = "") -> Stats:
        if not isinstance(d, dict):
            raise DataError(
                f"norm stats entry must be an object with mean/std/q01/q99, got {type(d).__name__}", path=where
            )
        arrs = {}
        for k in ("mean", "std", "q01", "q99"):
            if k not in d:
                raise DataError("norm stats entry lacks a field", path=where, key=k)
            try:
                arrs[k] = np.asarray(d[k], dtype=np.float64)
            except (TypeError, ValueError):
                raise DataError(
                    f"norm stats field is not a list of numbers: {str(d[k])[:60]}", path=where, key=k
                ) from None
        dims = {k: a.shape for k, a in arrs.items()}
        if len(set(dims.values())) != 1 or len(next(iter(dims.values()))) != 1:
            raise DataError(f"norm stats fields must be vectors of one length, got {dims}", path=where)
        return Stats(**arrs)

    @property
    def dim(self) -> int:
        return int(self.mean.shape[0])


@dataclasses.dataclass(frozen=True)
class NormStats:
    """Statistics for `state` and `actions`, as stored in `norm_stats.json`."""

    actions: Stats
    state: Stats
    metadata: dict = dataclasses.field(default_factory=dict, compare=False)

    def save(self, path: str | os.PathLike) -> None:
        payload = {"norm_stats": {"actions": self.actions.to_json(), "state": self.state.to_json()}}
        if self.metadata:
            payload["metadata"] = self.metadata
        atomic_write_text(path, json.dumps(payload, indent=2))

    @staticmethod
    def load(path: str | os.PathLike) -> NormStats:
        path = str(path)
        try:
            d = json.loads(pathlib.Path(path).read_text())
        except FileNotFoundError:
            raise DataError("norm stats file not found", path=path) from None
        except (OSError, json.JSONDecodeError) as e:
            raise DataError(f"unreadable norm stats ({e})", path=path) from None
        if not isinstance(d, dict) or "norm_stats" not in d:
            raise DataError("not an openpi norm_stats.json (no top-level 'norm_stats')", path=path, key="norm_stats")
        ns = d["norm_stats"]
        for k in ("actions", "state"):
            if not isinstance(ns, dict) or k not in ns:
                raise DataError("norm stats lack an entry", path=path, key=f"norm_stats/{k}")
        return NormStats(
            Stats.from_json(ns["actions"], path), Stats.from_json(ns["state"], path), d.get("metadata", {})
        )


def _binary_mask(dim: int, binary_dims) -> np.ndarray:
    mask = np.zeros(dim, dtype=bool)
    for d in binary_dims:
        mask[d] = True
    return mask


def normalize(x, stats: Stats | None, mode: str, *, binary_dims=(), clip: bool = False, xp=np):
    """Normalise the last axis of `x`. `xp` is numpy, jax.numpy or tensorflow (graph-side use)."""
    if mode not in MODES:
        raise ValueError(f"unknown normalisation mode '{mode}' (known: {MODES})")
    if mode == "none" or stats is None:
        return x
    dt = getattr(x, "dtype", np.float32)
    f32 = lambda a: a.astype(np.float32) if xp is not np else a  # noqa: E731  (keep tf/jax in f32)
    if mode == "mean_std":
        y = (x - f32(stats.mean)) / f32(stats.std + EPS)
    else:
        y = (x - f32(stats.q01)) / f32(stats.q99 - stats.q01 + EPS) * 2.0 - 1.0
        if clip:
            y = xp.minimum(xp.maximum(y, -1.0), 1.0)
    if len(binary_dims):
        y = xp.where(_binary_mask(stats.dim, binary_dims), x, y)
    return y if xp is not np else y.astype(dt, copy=False)


def unnormalize(y, stats: Stats | None, mode: str, *, binary_dims=(), xp=np):
    """Inverse of `normalize` (exact unless `clip` cut values off)."""
    if mode not in MODES:
        raise ValueError(f"unknown normalisation mode '{mode}' (known: {MODES})")
    if mode == "none" or stats is None:
        return y
    dt = getattr(y, "dtype", np.float32)
    f32 = lambda a: a.astype(np.float32) if xp is not np else a  # noqa: E731
    if mode == "mean_std":
        x = y * f32(stats.std + EPS) + f32(stats.mean)
    else:
        x = (y + 1.0) / 2.0 * f32(stats.q99 - stats.q01 + EPS) + f32(stats.q01)
    if len(binary_dims):
        x = xp.where(_binary_mask(stats.dim, binary_dims), y, x)
    return x if xp is not np else x.astype(dt, copy=False)


def stats_from_asset(asset) -> NormStats | None:
    """NormStats from a checkpoint's `norm_stats` asset (openpi's file layout as a dict); None for none."""
    if not asset:
        return None
    ns = asset["norm_stats"]
    return NormStats(
        Stats.from_json(ns["actions"], "tokenizer assets"),
        Stats.from_json(ns["state"], "tokenizer assets"),
        asset.get("metadata", {}),
    )


@dataclasses.dataclass(frozen=True)
class Normalizer:
    """State and actions between dataset units and model units, as a checkpoint was trained.

    `stats` None (a checkpoint trained without normalisation) maps everything through unchanged.
    Every method takes `xp`: numpy (the default: the input is converted to float32 first, the state's
    size is checked) or jax.numpy (traceable inside jit: arrays pass in as they are)."""

    stats: NormStats | None = None
    mode: str = "none"
    clip: bool = True  # quantile mode: clip normalised values to [-1, 1]
    action_binary_dims: tuple[int, ...] = GRIPPER_DIMS  # never normalised (the gripper)

    def __post_init__(self):
        if self.mode not in MODES:
            raise DataError(f"unknown normalisation mode '{self.mode}' (known: {MODES})", key="normalization")

    @staticmethod
    def from_asset(asset: dict | None) -> Normalizer:
        """From a checkpoint's `norm_stats` asset (`train/norm_stats.py: norm_stats_asset`); None or {}: identity."""
        if not asset:
            return Normalizer()
        if "normalization" not in asset:
            raise DataError(
                "norm stats asset lacks the normalisation mode", path="tokenizer assets", key="normalization"
            )
        st = stats_from_asset(asset)
        binary = gripper_dims(st.actions.dim) if st is not None else GRIPPER_DIMS  # the gripper: the last dim
        return Normalizer(st, asset["normalization"], asset.get("clip_normalized", True), binary)

    @property
    def state_dim(self) -> int | None:
        """The state size the statistics describe (None without statistics)."""
        return None if self.stats is None else self.stats.state.dim

    def normalize_state(self, state, *, xp=np):
        """Raw state (..., S) -> model units (no binary dims); None passes through."""
        if self.stats is None or state is None:
            return state
        s = np.asarray(state, np.float32) if xp is np else state
        d = self.stats.state.dim
        if s.shape[-1] != d:
            raise DataError(f"state has {s.shape[-1]} dims, the policy's statistics have {d}")
        return normalize(s, self.stats.state, self.mode, clip=self.clip, xp=xp)

    def normalize_actions(self, actions, *, xp=np):
        """Actions (..., A) in dataset units -> model units (the binary dims kept)."""
        a = np.asarray(actions, np.float32) if xp is np else actions
        if self.stats is None:
            return a
        return normalize(a, self.stats.actions, self.mode, binary_dims=self.action_binary_dims, clip=self.clip, xp=xp)

    def unnormalize_actions(self, actions, *, xp=np):
        """Actions (..., A) in model units -> dataset units (numpy without statistics: dtype kept)."""
        if self.stats is None:
            return np.asarray(actions) if xp is np else actions
        a = np.asarray(actions, np.float32) if xp is np else actions
        return unnormalize(a, self.stats.actions, self.mode, binary_dims=self.action_binary_dims, xp=xp)
