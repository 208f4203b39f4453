"""The tf.data input pipeline: RLDS mixture -> host-local batches of frames.

Per dataset:  read files in parallel (this host's share; file list shuffled [and repeated]) ->
              one map per episode: parse -> standardise -> check -> chunk actions (H) -> normalise
              -> flatten to frames
Then:         mix datasets by weight -> shuffle (images still JPEG) -> decode + resize -> batch -> prefetch

A batch (host-local, leading axis = batch_size / process_count) is a dict of numpy arrays:

    dataset, episode_id, language   bytes  [B]
    step, episode_length            int32  [B]
    state                           f32    [B, S]       normalised
    actions                         f32    [B, H, A]    canonical, normalised (gripper dim untouched); A = 7,
                                                         MetaWorld 4 (the datasets' layouts must agree)
    action_is_pad                   bool   [B, H]       True past the episode end
    images      {camera: uint8 [B, h, w, 3]}            absent in actions-only mode
    image_masks {camera: bool [B]}                      False for missing / all-zero dummy views

Deterministic for a given seed (ordered parallel maps, seeded file/frame shuffles and mixing).
"""

from __future__ import annotations

import logging
import pathlib
import shutil

import jax
import numpy as np

from mint_jax.data import episode_filter, rlds, standardize
from mint_jax.data._tf import tf
from mint_jax.data.chunking import chunk_actions
from mint_jax.data.config import DataConfig
from mint_jax.data.dataset import (
    OpenedDataset,
    iterate_numpy,
    open_dataset,
    translate_tf_error,
)
from mint_jax.data.multihost import to_global_batch
from mint_jax.data.normalize import NormStats, normalize
from mint_jax.data.stats import compute_norm_stats
from mint_jax.errors import ConfigError, DataError

log = logging.getLogger(__name__)


_PER_STEP = ("step", "language", "state", "actions", "images")


def _short_episode_policy(ep, cfg: DataConfig, keep=None):
    """Apply `cfg.short_episodes` to one canonical episode (inside the per-episode map).

    'drop' keeps no frames of an episode shorter than H; 'pad' keeps every non-empty one (an empty
    episode has no frames anyway); 'error' stops with the episode's id, unless `keep` (tf.bool: the
    episode filter's verdict) is False.
    """
    h = cfg.horizon
    t = tf.shape(ep["actions"])[0]
    if cfg.short_episodes == "pad":
        return ep
    if cfg.short_episodes == "drop":
        n = tf.where(t >= h, t, 0)
        return {k: (tf.nest.map_structure(lambda x: x[:n], v) if k in _PER_STEP else v) for k, v in ep.items()}
    ok = tf.debugging.Assert(
        t >= h if keep is None else tf.logical_or(t >= h, tf.logical_not(keep)),
        [
            standardize.ERROR_MARKER,
            ep["episode_id"],
            "episode has",
            t,
            f"steps, fewer than the action horizon H={h} (set short_episodes='drop' or 'pad' to accept such episodes)",
        ],
    )
    with tf.control_dependencies([ok]):
        return {**ep, "actions": tf.identity(ep["actions"])}


# Largest file index / record index / step count a frame's float32-packed ids hold exactly.
_F32_EXACT = 1 << 24


def _frames_fn(ds: OpenedDataset, stats: NormStats | None, cfg: DataConfig, state_dim: int, file_offset: int):
    """Canonical episode -> its frames `[T, ...]` (unbatched later): normalise, chunk, pack.

    Every numeric per-frame field travels in one float32 tensor `packed` = [state S | actions H*A |
    action_is_pad H | file, record, step, T] (ids are integers < 2**24, exact in float32); `Loader`
    unpacks it into the documented batch. unbatch, shuffle and batch pay per tensor per frame, and
    at actions-only rates that cost dominates (benchmarks/data_throughput.py); strings cost the most,
    so `dataset` / `episode_id` are rebuilt from the ids per batch.
    """
    with_images = not cfg.actions_only
    mode, h, d = cfg.normalization, cfg.horizon, ds.layout.action_dim
    a_stats, binary = stats and stats.actions, standardize.gripper_dims(d)

    def norm_actions(a):
        return normalize(a, a_stats, mode, binary_dims=binary, clip=cfg.clip_normalized, xp=tf)

    def fn(ep):
        t = tf.shape(ep["actions"])[0]
        # Normalise [T, A] then chunk: elementwise, so equal to normalising [T, H, A] (chunking.py).
        zero = norm_actions(tf.zeros([1, d]))[0]
        chunks, is_pad = chunk_actions(norm_actions(ep["actions"]), h, cfg.pad_mode, binary, zero=zero)
        state = normalize(ep["state"], stats and stats.state, mode, clip=cfg.clip_normalized, xp=tf)
        if state_dim > ds.state_dim:
            state = tf.pad(state, [[0, 0], [0, state_dim - ds.state_dim]])
        ok = tf.debugging.Assert(
            t < _F32_EXACT, [standardize.ERROR_MARKER, ep["episode_id"], "episode has", t, "steps, more than 2**24"]
        )
        with tf.control_dependencies([ok]):
            ids = tf.cast(
                tf.stack(
                    [
                        tf.fill([t], ep["file_index"] + file_offset),
                        tf.fill([t], tf.cast(ep["record_index"], tf.int32)),
                        ep["step"],
                        tf.fill([t], t),
                    ],
                    axis=1,
                ),
                tf.float32,
            )
        packed = tf.concat(
            [
                tf.ensure_shape(state, [None, state_dim]),
                tf.reshape(tf.ensure_shape(chunks, [None, h, d]), [t, h * d]),
                tf.cast(is_pad, tf.float32),
                ids,
            ],
            axis=1,
        )
        out = {"packed": packed, "language": ep["language"]}
        if with_images:
            out["images"] = {cam: ep["images"].get(cam, tf.fill([t], "")) for cam in cfg.cameras}
        return out

    return fn


def _episode_frames_fn(ds: OpenedDataset, stats: NormStats | None, cfg: DataConfig, state_dim: int, file_offset: int):
    """One map per episode: parse -> standardise -> short-episode policy -> frames.

    Written as one function (not a chain of maps) because every tf.data stage hands each element
    over between threads; per episode that is cheap, but it is measurable at actions-only rates.
    """
    keys = standardize.read_keys(ds.layout, not cfg.actions_only, cfg.cameras)
    parse = rlds.make_parse_fn(ds.source, keys, episode_filter.parse_keys(ds.spec))
    canon = standardize.make_standardize_fn(ds.layout, ds.name, with_images=not cfg.actions_only, cameras=cfg.cameras)
    frames = _frames_fn(ds, stats, cfg, state_dim, file_offset)
    filtered = episode_filter.active(ds.spec)

    def fn(file_index, record_index, record):
        ep = canon(parse(file_index, record_index, record))
        if not filtered:
            return frames(_short_episode_policy(ep, cfg))
        # a filtered-out episode yields no frames (its rows sliced away: one map, no tf.data filter stage)
        keep = episode_filter.keep_episode_tf(ds.spec, ep)
        ep = _short_episode_policy({k: v for k, v in ep.items() if k != "metadata"}, cfg, keep)
        n = tf.where(keep, tf.shape(ep["actions"])[0], 0)
        return frames({k: (tf.nest.map_structure(lambda x: x[:n], v) if k in _PER_STEP else v) for k, v in ep.items()})

    return fn


def camera_sources(datasets: list[OpenedDataset], cameras) -> dict:
    """camera -> (stored (h, w) sizes across datasets, None where unknown; whether every dataset has it)."""
    out = {}
    for cam in cameras:
        sizes, everywhere = set(), True
        for d in datasets:
            key = d.layout.cameras.get(cam)
            if key is None:
                everywhere = False
                continue
            node = d.source.step_features
            for part in key.split("/"):
                node = node[part]
            shape = getattr(node, "shape", None)
            sizes.add(tuple(shape[:2]) if shape and None not in shape[:2] else None)
        out[cam] = (sizes, everywhere)
    return out


def _decode_fn(cfg: DataConfig, sources: dict):
    """Decode + resize every camera; the mask is False for missing and all-zero views.

    What can be decided from the datasets' feature specs (`camera_sources`) is decided here, not per
    frame: a camera every dataset has needs no presence test, and one stored at the target size
    everywhere needs no resize (or, stored elsewhere at known other sizes, always a resize).
    """
    h, w = cfg.image_size

    def resized(img):
        return tf.cast(
            tf.clip_by_value(tf.round(tf.image.resize(img, (h, w), method="bilinear", antialias=True)), 0, 255),
            tf.uint8,
        )

    def decoder(sizes):
        def decode_one(jpeg):
            img = tf.io.decode_jpeg(jpeg, channels=3)
            if sizes == {(h, w)}:
                out = img
            elif None not in sizes and (h, w) not in sizes:
                out = resized(img)
            else:
                same = (tf.shape(img)[0] == h) & (tf.shape(img)[1] == w)
                out = tf.cond(same, lambda: img, lambda: resized(img))
            return tf.ensure_shape(out, [h, w, 3])

        return decode_one

    def fn(frame):
        images, masks = {}, {}
        for cam, jpeg in frame["images"].items():
            sizes, everywhere = sources.get(cam, ({None}, False))
            decode_one = decoder(sizes)
            if everywhere:
                img, present = decode_one(jpeg), True
            else:
                present = tf.strings.length(jpeg) > 0
                img = tf.cond(present, lambda j=jpeg, dec=decode_one: dec(j), lambda: tf.zeros([h, w, 3], tf.uint8))
            images[cam] = img
            # Bridge pads missing views with all-zero JPEGs (and its has_image_* flags lie).
            masks[cam] = tf.logical_and(present, tf.reduce_max(img) > 0)
        return {**frame, "images": images, "image_masks": masks}

    return fn


def resolve_norm_stats(datasets: list[OpenedDataset], cfg: DataConfig) -> list[NormStats | None]:
    """Load each dataset's statistics (or compute them once, with a progress bar)."""

    out = []
    for d in datasets:
        if cfg.normalization == "none":
            out.append(None)
            continue
        if d.spec.norm_stats:
            st = NormStats.load(d.spec.norm_stats)
        else:
            log.warning(
                "no norm_stats for %s: computing them now (precompute with `mint data stats`)", d.source.directory
            )
            st = compute_norm_stats([d], state_min_range=cfg.state_min_range)
        check_stats_sizes(st, d, d.spec.norm_stats or str(d.source.directory))
        out.append(st)
    return out


def check_stats_sizes(st: NormStats | None, d: OpenedDataset, where: str) -> None:
    """Statistics must have the dataset's state and action sizes (else the graph fails)."""
    if st is not None and (st.state.dim != d.state_dim or st.actions.dim != d.layout.action_dim):
        raise DataError(
            f"statistics have state/action sizes {st.state.dim}/{st.actions.dim}, "
            f"but {d.name} has {d.state_dim}/{d.layout.action_dim}",
            path=where,
        )


def common_action_dim(datasets: list[OpenedDataset]) -> int:
    """The one action size of a mixture (its layouts' `action_dim`); a ConfigError naming them if they differ."""
    dims = {d.name: d.layout.action_dim for d in datasets}
    if len(set(dims.values())) > 1:
        raise ConfigError(f"datasets have different action sizes {dims}: one mixture needs one action layout")
    return next(iter(dims.values()))


class Loader:
    """Host-local batches from a `DataConfig`; iterate for numpy dicts, or `global_batches(...)`.

    `process_index` / `process_count` default to JAX's (`jax.process_index()` / `process_count()`).
    """

    def __init__(
        self,
        cfg: DataConfig,
        *,
        process_index: int | None = None,
        process_count: int | None = None,
        norm_stats: list[NormStats | None] | None = None,
    ):
        if process_index is None or process_count is None:
            process_index, process_count = jax.process_index(), jax.process_count()
        if cfg.batch_size % process_count:
            raise ConfigError(f"global batch_size {cfg.batch_size} is not divisible by {process_count} processes")
        self.cfg = cfg
        self.process_index, self.process_count = process_index, process_count
        self.local_batch_size = cfg.batch_size // process_count
        self.datasets = [open_dataset(s) for s in cfg.datasets]
        dims = {d.name: d.state_dim for d in self.datasets}
        self.state_dim = max(dims.values()) if cfg.state_dim is None else cfg.state_dim
        if cfg.state_dim is None and len(set(dims.values())) > 1:
            raise ConfigError(
                f"datasets have different state sizes {dims}: set DataConfig.state_dim "
                f"(e.g. {max(dims.values())}) to zero-pad them to one size"
            )
        self.action_dim = common_action_dim(self.datasets)
        if any(v > self.state_dim for v in dims.values()):
            raise ConfigError(f"DataConfig.state_dim={cfg.state_dim} is smaller than a dataset's state {dims}")
        if not cfg.actions_only:
            known = {c for d in self.datasets for c in d.layout.cameras}
            unknown = [c for c in cfg.cameras if c not in known]
            if unknown:
                raise ConfigError(
                    f"DataConfig.cameras {unknown} exist in none of the datasets (they have {sorted(known)})"
                )
        if norm_stats is None:
            norm_stats = resolve_norm_stats(self.datasets, cfg)
        elif len(norm_stats) != len(self.datasets):
            raise ConfigError(f"{len(norm_stats)} norm_stats for {len(self.datasets)} datasets")
        elif cfg.normalization != "none":  # given by a trainer: a --norm-stats file, the tokenizer's statistics
            for d, st in zip(self.datasets, norm_stats):
                check_stats_sizes(st, d, f"the statistics given for {d.source.directory}")
        self.norm_stats = norm_stats
        self.files = [f for d in self.datasets for f in d.source.files]
        records = max(
            fi.examples_in_shard
            for d in self.datasets
            for fi in d.source.builder.info.splits[d.source.split.split("[")[0]].file_instructions
        )
        if len(self.files) >= _F32_EXACT or records >= _F32_EXACT:
            raise ConfigError(
                f"{len(self.files)} files / {records} episodes in one file: frame ids "
                f"are packed as float32 and must stay below 2**24"
            )
        # per global file index (the high half of a frame's episode key): id prefix and dataset name
        self._prefixes = np.array([pathlib.Path(f).name.encode() + b"__" for f in self.files], dtype="S")
        self._names = np.array([d.name.encode() for d in self.datasets for _ in d.source.files], dtype=object)
        self.dataset = self._build()

    def _build(self) -> tf.data.Dataset:
        cfg = self.cfg
        n_streams = cfg.streams or self.process_count
        if n_streams % self.process_count:
            raise ConfigError(f"DataConfig.streams={n_streams} is not divisible by the {self.process_count} processes")
        per_host = n_streams // self.process_count
        mine = range(self.process_index * per_host, (self.process_index + 1) * per_host)
        parts = [self._stream(j, n_streams, self.local_batch_size // per_host) for j in mine]
        if len(parts) == 1:
            ds = parts[0]
        else:  # this host's rows of the global batch: its streams' sub-batches, in stream order
            ds = tf.data.Dataset.zip(tuple(parts)).map(
                lambda *bs: tf.nest.map_structure(lambda *xs: tf.concat(xs, axis=0), *bs)
            )
        options = tf.data.Options()
        options.deterministic = True
        opt = options.experimental_optimization
        opt.map_parallelization = True
        return ds.with_options(options).prefetch(cfg.prefetch)

    def _stream(self, index: int, count: int, batch: int) -> tf.data.Dataset:
        """Sub-stream `index` of `count`: its share of every dataset, mixed, shuffled, decoded, batched."""
        cfg = self.cfg
        seed = cfg.seed + 7919 * index
        streams, offset = [], 0
        for i, (d, st) in enumerate(zip(self.datasets, self.norm_stats)):
            records = rlds.read_records(
                d.source,
                shuffle=cfg.shuffle,
                seed=seed + i,
                process_index=index,
                process_count=count,
                parallel_reads=cfg.parallel_reads,
                repeat=cfg.repeat,
            )
            fn = _episode_frames_fn(d, st, cfg, self.state_dim, offset)
            streams.append(records.map(fn, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True).unbatch())
            offset += len(d.source.files)
        if len(streams) == 1:
            ds = streams[0]
        else:
            total = sum(s.weight for s in cfg.datasets)
            ds = tf.data.Dataset.sample_from_datasets(
                streams, weights=[s.weight / total for s in cfg.datasets], seed=seed, stop_on_empty_dataset=False
            )
        if cfg.shuffle:
            ds = ds.shuffle(cfg.shuffle_buffer, seed=seed, reshuffle_each_iteration=True)
        if not cfg.actions_only:
            decode = _decode_fn(cfg, camera_sources(self.datasets, cfg.cameras))
            ds = ds.map(decode, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
        return ds.batch(batch, drop_remainder=cfg.repeat)

    def _unpack(self, batch):
        """Packed tf.data fields (`_frames_fn`) -> the documented batch; ids -> strings."""
        s, h, d = self.state_dim, self.cfg.horizon, self.action_dim
        packed = batch.pop("packed")
        batch["state"] = packed[:, :s]
        batch["actions"] = packed[:, s : s + h * d].reshape(-1, h, d)
        batch["action_is_pad"] = packed[:, s + h * d : s + h * d + h] > 0.5
        file, record, step, length = packed[:, s + h * d + h :].astype(np.int64).T
        batch["dataset"] = self._names[file]
        batch["episode_id"] = np.char.add(self._prefixes[file], record.astype("S")).astype(object)
        batch["step"] = step.astype(np.int32)
        batch["episode_length"] = length.astype(np.int32)
        return batch

    def __iter__(self):
        for batch in iterate_numpy(self.dataset, self.files):
            yield self._unpack(batch)

    def checkpointable(self) -> DataIterator:
        """The batches as an iterator whose position can be saved and restored (exact resume)."""
        return DataIterator(self)

    def global_batches(self, sharding):
        """Yield batches as global `jax.Array`s laid out by `sharding` (see `multihost.py`)."""

        for batch in self:
            yield to_global_batch(batch, sharding)


class DataIterator:
    """A Loader's batches with a savable position: a tf.data iterator checkpoint holds every reader's offset,
    the shuffle buffers' contents and the random state, so a run restored at step k sees exactly the batches
    k+1, k+2, ... the uninterrupted run saw. The checkpoint size is dominated by the shuffle buffer
    (`shuffle_buffer` encoded frames: JPEG bytes for image streams).

        it = loader.checkpointable(); batch = next(it); it.save(dir); it.restore(dir)
    """

    def __init__(self, loader: Loader):
        self._loader = loader
        self._it = iter(loader.dataset)
        self._ckpt = tf.train.Checkpoint(iterator=self._it)

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        try:
            batch = self._it.get_next()
        except tf.errors.OutOfRangeError:
            raise StopIteration from None
        except tf.errors.OpError as e:
            raise translate_tf_error(e, self._loader.files, None) from None
        return self._loader._unpack(tf.nest.map_structure(lambda t: t.numpy(), batch))

    def save(self, directory) -> pathlib.Path:
        """Write the position to `directory` (complete or absent: written to a sibling, then renamed)."""

        d = pathlib.Path(directory)
        tmp = d.with_name(d.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self._ckpt.write(str(tmp / "iterator"))
        shutil.rmtree(d, ignore_errors=True)
        tmp.rename(d)
        return d

    def restore(self, directory) -> None:
        d = pathlib.Path(directory)
        if not (d / "iterator.index").exists():
            raise DataError(f"{d}: no saved data position (iterator.index)")
        try:
            self._ckpt.read(str(d / "iterator")).assert_consumed()
        except (tf.errors.OpError, AssertionError, ValueError) as e:
            raise DataError(
                f"{d}: the saved data position does not fit this data config ({type(e).__name__}: {str(e)[:200]})"
            ) from None
