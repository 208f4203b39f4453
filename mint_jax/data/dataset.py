"""An opened dataset (source + layout + checked shapes) and its canonical episode stream.

A LeRobot dataset (v2.x / v3.0 folder, or `hf://datasets/...`) opens as its RLDS copy (`lerobot.rlds_copy`: converted
once into the cache, then reused), so everything downstream reads RLDS.

Also owns the translation of TensorFlow runtime errors into `DataError`s that name the file and
episode: in-graph checks raise `tf.debugging.Assert` errors tagged with `ERROR_MARKER`, and a
truncated/corrupt TFRecord (TF reports only a byte offset) is located by scanning the files.
"""

from __future__ import annotations

import dataclasses
import pathlib
import re

from mint_jax.data import episode_filter, lerobot, rlds, standardize
from mint_jax.data._tf import tf
from mint_jax.data.config import DatasetSpec
from mint_jax.errors import DataError


@dataclasses.dataclass(frozen=True)
class OpenedDataset:
    spec: DatasetSpec
    source: rlds.RldsSource
    layout: standardize.Layout
    state_dim: int

    @property
    def name(self) -> str:
        return self.source.name


def open_dataset(spec: DatasetSpec | str) -> OpenedDataset:
    """Open and check one dataset: its files exist, its layout's keys exist, actions have the layout's size.

    `spec.path`: an RLDS folder, or a LeRobot one (read through its RLDS copy, converted on first use)."""
    if isinstance(spec, (str, pathlib.Path)):
        spec = DatasetSpec(path=str(spec))
    source = rlds.open_rlds(lerobot.rlds_copy(spec.path), spec.split)
    layout = standardize.get_layout(
        spec.layout, source, keys=spec.keys, gripper_open=spec.gripper_open, gripper_closed=spec.gripper_closed
    )
    state_dim = standardize.validate_layout(layout, source)
    return OpenedDataset(spec, source, layout, state_dim)


def canonical_episodes(
    ds: OpenedDataset,
    *,
    with_images: bool,
    shuffle: bool = False,
    seed: int = 0,
    process_index: int = 0,
    process_count: int = 1,
    parallel_reads: int = 16,
    cameras=None,
) -> tf.data.Dataset:
    """Episodes in the canonical schema (`standardize.py`), images still JPEG bytes.

    `cameras` restricts the views that are read (default: all of the layout's)."""
    raw = rlds.read_episodes(
        ds.source,
        standardize.read_keys(ds.layout, with_images, cameras),
        episode_filter.parse_keys(ds.spec),
        shuffle=shuffle,
        seed=seed,
        process_index=process_index,
        process_count=process_count,
        parallel_reads=parallel_reads,
    )
    fn = standardize.make_standardize_fn(ds.layout, ds.name, with_images=with_images, cameras=cameras)
    eps = raw.map(fn, num_parallel_calls=tf.data.AUTOTUNE, deterministic=True)
    if episode_filter.active(ds.spec):
        eps = eps.filter(lambda ep: episode_filter.keep_episode_tf(ds.spec, ep))
    return eps


_BRACKETS = re.compile(r"\[([^\[\]]*)\]")


def translate_tf_error(err: Exception, files, directory=None) -> DataError:
    """A `DataError` naming the file (and episode) behind a TF runtime error."""
    msg = getattr(err, "message", None) or str(err)
    by_name = {pathlib.Path(f).name: str(f) for f in files}
    if standardize.ERROR_MARKER in msg:
        # TF's Assert message: "... [MARKER] [episode] [reason...]\n\t [[{{node ...}}]] [Op:...]"
        fields = _BRACKETS.findall(msg.split(standardize.ERROR_MARKER, 1)[1].split("\n", 1)[0])
        episode = fields[0] if fields else None
        reason = " ".join(f.strip() for f in fields[1:]).replace("\\'", "'") or "invalid episode"
        fname = episode.split("__")[0] if episode else None
        return DataError(reason, path=by_name.get(fname, str(directory or "")), episode=episode)
    if isinstance(err, tf.errors.DataLossError) or "record" in msg.lower() or "parse" in msg.lower():
        bad = rlds.find_corrupt_files(files)
        if bad:
            more = f" (and {len(bad) - 1} more: {', '.join(b[0] for b in bad[1:])})" if len(bad) > 1 else ""
            return DataError(f"corrupt or truncated TFRecord: {bad[0][1]}{more}", path=bad[0][0])
    first = msg.strip().splitlines()[0] if msg.strip() else type(err).__name__
    return DataError(
        f"TensorFlow could not read the dataset ({type(err).__name__}: {first})",
        path=str(directory or (files[0] if files else "")),
    )


def iterate_numpy(ds: tf.data.Dataset, files, directory=None):
    """Iterate `ds` as numpy, turning TF runtime errors into `DataError`s."""
    it = iter(ds.as_numpy_iterator())
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except tf.errors.OpError as e:
            raise translate_tf_error(e, files, directory) from None
        yield item
