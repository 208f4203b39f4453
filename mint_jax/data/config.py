"""Typed, frozen configuration of the data pipeline (presets live in `configs/data.py`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from mint_jax.data.episode_filter import check_patterns
from mint_jax.errors import ConfigError

NORM_MODES = ("none", "mean_std", "quantile")
PAD_MODES = ("hold", "repeat", "zero")
SHORT_EPISODE_POLICIES = ("error", "drop", "pad")


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """One RLDS dataset in a mixture.

    path:       dataset folder (`.../bridge_dataset`, `.../libero_10_no_noops` or its `1.0.0`).
    weight:     sampling weight in the mixture (normalised over the mixture).
    layout:     'auto' (detect bridge / libero), 'bridge', 'libero' or 'generic' (needs `keys`).
    keys:       generic layout key mapping, e.g. {'action': 'action', 'state': 'observation/state',
                'image.primary': 'observation/image', 'language': 'language_instruction'}.
    norm_stats: path of a `norm_stats.json` (from `mint data stats`); computed on the fly if None.
    include / exclude: episode filters, regular expressions searched in each episode's
                `episode_metadata/file_path` + its first instruction (`episode_filter.py`): an episode is read
                when it matches some `include` pattern (or there is none) and no `exclude` pattern.
    """

    path: str
    weight: float = 1.0
    split: str = "train"
    layout: str = "auto"
    keys: Mapping[str, str] | None = None
    gripper_open: float = 1.0  # generic layout only: raw value meaning "open"
    gripper_closed: float = 0.0  # generic layout only: raw value meaning "closed"
    norm_stats: str | None = None
    include: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()

    def __post_init__(self):
        for field in ("include", "exclude"):
            object.__setattr__(self, field, check_patterns(getattr(self, field), field))


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """The whole input pipeline. `batch_size` is global: each of n hosts yields batch_size / n.

    horizon:        H, actions per chunk (from step t: a[t], ..., a[t+H-1]).
    pad_mode:       what fills a chunk past the episode end (`action_is_pad` is True there):
                    'hold'   zero motion deltas, gripper held at its last value (default: "stay put"),
                    'repeat' the last action repeated, 'zero' all zeros (gripper too).
    short_episodes: episodes shorter than H: 'error' (names the episode), 'drop', or 'pad'.
    actions_only:   no images at all (tokenizer training): nothing is decoded.
    cameras:        canonical camera names in every frame; a dataset without one gets zeros and
                    image_masks False.
    state_min_range: state quantile ranges narrower than this are widened to it when statistics are
                    computed (`normalize.Stats.of`): near-constant dims are not noise amplifiers.
    state_dim:      pad state vectors with zeros to this size (needed when mixing datasets whose
                    state sizes differ); None keeps the dataset's own size.
    shuffle:        shuffle files and frames (seeded). Off for evaluation / inspection.
    repeat:         loop forever (training). Off: one pass, last partial batch kept.
    streams:        independent sub-streams the global stream is made of (None: one per host). Stream j
                    reads share j of S of the data with its own seed and yields batch_size / S rows of
                    every global batch; host i of n runs streams [i*S/n, (i+1)*S/n). With a fixed S the
                    global batches are the same for any host count dividing S (1 host x 8 devices and
                    2 hosts x 4 devices train on identical batches).
    """

    datasets: tuple[DatasetSpec, ...]
    horizon: int = 16
    batch_size: int = 32
    normalization: str = "quantile"
    clip_normalized: bool = True
    state_min_range: float = 0.0
    pad_mode: str = "hold"
    short_episodes: str = "error"
    actions_only: bool = False
    cameras: tuple[str, ...] = ("primary", "wrist")
    image_size: tuple[int, int] = (224, 224)
    state_dim: int | None = None
    shuffle: bool = True
    shuffle_buffer: int = 10_000
    repeat: bool = True
    seed: int = 0
    parallel_reads: int = 16
    prefetch: int = 2
    streams: int | None = None

    def __post_init__(self):
        if not self.datasets:
            raise ConfigError("DataConfig.datasets is empty: give at least one DatasetSpec")
        for name, value, allowed in (
            ("normalization", self.normalization, NORM_MODES),
            ("pad_mode", self.pad_mode, PAD_MODES),
            ("short_episodes", self.short_episodes, SHORT_EPISODE_POLICIES),
        ):
            if value not in allowed:
                raise ConfigError(f"DataConfig.{name}='{value}' is not one of {allowed}")
        if self.horizon < 1:
            raise ConfigError(f"DataConfig.horizon must be >= 1, got {self.horizon}")
        if self.batch_size < 1:
            raise ConfigError(f"DataConfig.batch_size must be >= 1, got {self.batch_size}")
        if self.state_dim is not None and self.state_dim < 1:
            raise ConfigError(f"DataConfig.state_dim must be None or >= 1, got {self.state_dim}")
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ConfigError(f"DataConfig.image_size must be (height, width) >= 1, got {self.image_size}")
        if self.shuffle_buffer < 1:
            raise ConfigError(f"DataConfig.shuffle_buffer must be >= 1, got {self.shuffle_buffer}")
        if self.streams is not None and (self.streams < 1 or self.batch_size % self.streams):
            raise ConfigError(f"DataConfig.streams={self.streams} must be >= 1 and divide batch_size {self.batch_size}")
        if any(d.weight <= 0 for d in self.datasets):
            raise ConfigError(f"dataset weights must be > 0, got {[d.weight for d in self.datasets]}")

    def replace(self, **kw) -> DataConfig:
        return dataclasses.replace(self, **kw)
