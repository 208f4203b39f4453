"""Open RLDS datasets from a directory and read episodes as whole trajectories.

Datasets are opened with `tfds.builder_from_directory`, never by registered name: `bridge` is a
registered TFDS builder whose `_info()` reaches for the network. The directory name is never used to
derive file names (OpenVLA's `libero_10_no_noops` holds files named `liber_o10-*`); file names come
from `dataset_info.json`.

Episodes are read dlimp-style, one element = one whole trajectory of `[T, ...]` tensors with images
still JPEG-encoded, but only the keys a pipeline needs are parsed (the builder's serialized spec
tells their dtypes and shapes). Each episode carries `episode_id` = `<file>__<index>` (TFDS's
`tfds_id` format), unique, naming the record in error messages.

Multi-host reading: host i of n reads whole files (`files[i::n]`) when the split has at least n
shards, otherwise an exact contiguous range of episodes (`tfds.even_splits`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import re

from mint_jax import hub
from mint_jax.data._tf import tf, tfds
from mint_jax.errors import DataError

_VERSION_RE = re.compile(r"^\d+\.\d+\.\d+$")


def resolve_dataset_dir(path: str | pathlib.Path) -> pathlib.Path:
    """The folder holding `dataset_info.json`: `path` itself, or its newest `X.Y.Z` version folder.

    Accepts `.../bridge_dataset`, `.../bridge_orig`, `.../libero_10_no_noops` or the version folder, or an
    `hf://datasets/OWNER/NAME[@REV][/FOLDER]` path (its folder in the Hub cache: `mint_jax/hub.py`).
    """
    p = pathlib.Path(hub.resolve(str(path))).expanduser()
    if not p.exists():
        raise DataError("no such dataset directory", path=str(p))
    if not p.is_dir():
        raise DataError("expected a dataset directory, got a file", path=str(p))
    if (p / "dataset_info.json").is_file():
        return p
    versions = [
        d for d in p.iterdir() if d.is_dir() and _VERSION_RE.match(d.name) and (d / "dataset_info.json").is_file()
    ]
    if not versions:
        raise DataError(
            "unknown layout: no dataset_info.json here or in a version folder (X.Y.Z), and no meta/info.json; "
            "expected a TFDS/RLDS dataset such as bridge_dataset/1.0.0 or libero_10_no_noops/1.0.0, or a LeRobot "
            "dataset (meta/info.json with codebase_version v2.x or v3.0)",
            path=str(p),
        )
    return max(versions, key=lambda d: tuple(int(x) for x in d.name.split(".")))


@dataclasses.dataclass(frozen=True)
class RldsSource:
    """An opened RLDS split: the builder, its files and sizes."""

    directory: pathlib.Path
    builder: object  # tfds.core.ReadOnlyBuilder
    split: str
    files: tuple[str, ...]
    num_episodes: int
    num_steps: int | None  # from dataset_info when recorded, else None

    @property
    def name(self) -> str:
        return self.builder.info.name

    @property
    def features(self):
        return self.builder.info.features

    @property
    def step_features(self):
        return self.builder.info.features["steps"].feature


def open_rlds(path: str | pathlib.Path, split: str = "train") -> RldsSource:
    """Open `split` of the RLDS dataset at `path`, checking that every file it lists exists."""
    directory = resolve_dataset_dir(path)
    info_file = directory / "dataset_info.json"
    try:
        info = json.loads(info_file.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"unreadable dataset_info.json ({e})", path=str(info_file)) from None
    if not (directory / "features.json").is_file():
        raise DataError("unknown layout: features.json is missing next to dataset_info.json", path=str(directory))
    try:
        builder = tfds.builder_from_directory(str(directory))
    except Exception as e:  # TFDS raises a zoo of types for malformed metadata.
        raise DataError(f"not a readable TFDS dataset ({type(e).__name__}: {e})", path=str(directory)) from None
    if "steps" not in builder.info.features:
        raise DataError(
            "unknown layout: no 'steps' feature, so this is not an RLDS dataset "
            f"(top-level features: {sorted(builder.info.features.keys())})",
            path=str(directory / "features.json"),
            key="steps",
        )
    base = split.split("[")[0]
    if base not in builder.info.splits:
        raise DataError(f"no split '{base}' (available: {sorted(builder.info.splits.keys())})", path=str(directory))
    try:
        split_info = builder.info.splits[split]
        num_episodes = int(split_info.num_examples)
    except Exception as e:  # TFDS's message spans lines: keep the `mint: error:` report on one
        raise DataError(f"bad split '{split}': {' '.join(str(e).split())}", path=str(directory)) from None
    files = tuple(str(f) for f in builder.info.splits[base].filepaths)
    for f in files:
        if not pathlib.Path(f).is_file():
            raise DataError(f"file listed in dataset_info.json is missing (split '{base}')", path=f)
    if num_episodes == 0 or not files:
        raise DataError(f"empty dataset: split '{split}' has no episodes", path=str(directory))
    num_steps = None
    for s in info.get("splits", []):
        if s.get("name") == split and s.get("numSteps"):
            num_steps = int(s["numSteps"])
    return RldsSource(directory, builder, split, files, num_episodes, num_steps)


def host_share(source: RldsSource, process_index: int, process_count: int):
    """(split, input_context, mode) for host `process_index` of `process_count`.

    File-level when the split has at least `process_count` shards (each host opens only its files);
    element-level otherwise (an exact, contiguous range of episodes per host). Together the hosts
    read every episode exactly once per epoch.
    """
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} not in [0, {process_count})")
    if process_count == 1:
        return source.split, None, "all"
    sliced = "[" in source.split
    if not sliced and len(source.files) >= process_count:
        ctx = tf.distribute.InputContext(num_input_pipelines=process_count, input_pipeline_id=process_index)
        return source.split, ctx, "file"
    if source.num_episodes < process_count:
        raise DataError(
            f"split '{source.split}' has {source.num_episodes} episodes, fewer than "
            f"the {process_count} hosts reading it",
            path=str(source.directory),
        )
    return tfds.even_splits(source.split, n=process_count)[process_index], None, "element"


def file_instructions(source: RldsSource, process_index: int = 0, process_count: int = 1):
    """[(file, skip, take)] this host reads: whole files (file-level) or exact episode ranges."""
    split, ctx, mode = host_share(source, process_index, process_count)
    instr = source.builder.info.splits[split].file_instructions
    out = [
        (
            str(fi.filename),
            int(fi.skip),
            int(fi.take if fi.take is not None and fi.take >= 0 else fi.examples_in_shard - fi.skip),
        )
        for fi in instr
    ]
    if mode == "file":
        out = out[process_index::process_count]
    return [o for o in out if o[2] > 0]


def _serialized_spec(source: RldsSource, keys):
    """tf.io parse spec and per-key shapes for `keys` ('/'-paths inside `steps`) only.

    Parsing only what a pipeline uses is what makes actions-only reading cheap: image bytes of
    actions-only runs are never copied out of the record.
    """
    info = source.features.get_serialized_info()["steps"]
    spec, shapes = {}, {}
    for key in keys:
        node = info
        for part in key.split("/"):
            node = node[part]
        tf_dtype = tf.as_dtype(node.np_dtype) if node.np_dtype is not object else tf.string
        dtype = tf_dtype if tf_dtype in (tf.float32, tf.string, tf.float64) else tf.int64
        spec[f"steps/{key}"] = tf.io.FixedLenSequenceFeature([], dtype, allow_missing=True)
        shapes[key] = (tuple(node.shape[1:]), tf_dtype)
    return spec, shapes


def read_records(
    source: RldsSource,
    *,
    shuffle: bool = False,
    seed: int = 0,
    process_index: int = 0,
    process_count: int = 1,
    parallel_reads: int = 16,
    repeat: bool = False,
    buffer_size: int | None = None,
) -> tf.data.Dataset:
    """Serialized episodes `(file_index, record_index, record)` of this host's share.

    `file_index` indexes `source.files`; `record_index` is the record's position in its file.
    `shuffle` shuffles the order of files (seeded; reshuffled every epoch); `repeat` repeats the
    file list, so epochs follow each other without restarting the readers. Files are read
    `parallel_reads` at a time, interleaved record by record; the order is deterministic.
    `buffer_size` is TFRecordDataset's read buffer (None: TF's default, 256 KiB; raise it for
    network filesystems).
    """
    instr = file_instructions(source, process_index, process_count)
    if not instr:
        raise DataError(f"host {process_index} of {process_count} has no episodes to read", path=str(source.directory))
    position = {f: i for i, f in enumerate(source.files)}
    files, skips, takes = zip(*instr)
    ds = tf.data.Dataset.from_tensor_slices(
        (
            list(files),
            tf.constant([position[f] for f in files], tf.int32),
            tf.constant(skips, tf.int64),
            tf.constant(takes, tf.int64),
        )
    )
    if shuffle:
        ds = ds.shuffle(len(files), seed=seed, reshuffle_each_iteration=True)
    if repeat:
        ds = ds.repeat()

    def records(path, file_index, skip, take):
        recs = tf.data.TFRecordDataset(path, buffer_size=buffer_size).skip(skip).take(take)
        # Not `recs.enumerate(skip)`: measured ~15 us more per frame on the LIBERO fixture.
        indexed = tf.data.Dataset.zip((tf.data.Dataset.range(skip, skip + take), recs))
        return indexed.map(lambda i, r: (file_index, i, r))

    return ds.interleave(
        records,
        cycle_length=max(1, min(parallel_reads, len(files))),
        block_length=1,
        num_parallel_calls=tf.data.AUTOTUNE,
        deterministic=True,
    )


def make_parse_fn(source: RldsSource, keys, episode_keys=()):
    """`(file_index, record_index, record)` -> `{'steps': {key: [T, ...]}, 'episode_id', ...}`.

    `episode_keys`: episode-level string features (e.g. 'episode_metadata/file_path') also parsed, into
    `'metadata': {key: tf.string scalar}` ('' where the dataset does not have the key).

    Only `keys` ('/'-paths inside `steps`) are parsed; images stay JPEG bytes. `episode_id` is
    `<file name>__<record index>` (TFDS's `tfds_id` format); `file_index` / `record_index` are kept
    as integers for pipelines that carry ids per frame (cheaper than strings).
    """
    spec, shapes = _serialized_spec(source, keys)
    top = source.features.get_serialized_info()
    present = [k for k in episode_keys if has_path(top, k)]
    for k in present:
        spec[k] = tf.io.FixedLenFeature([], tf.string, default_value="")
    names = tf.constant([pathlib.Path(f).name for f in source.files])

    def parse(file_index, index, record):
        flat = tf.io.parse_single_example(record, spec)
        steps = {}
        for key, (shape, dtype) in shapes.items():
            x = flat[f"steps/{key}"]
            if x.dtype != dtype:
                x = tf.cast(x, dtype)
            steps[key] = tf.reshape(x, (-1, *shape)) if shape else x
        eid = tf.strings.join([tf.gather(names, file_index), "__", tf.strings.as_string(index)])
        out = {"steps": steps, "episode_id": eid, "file_index": file_index, "record_index": index}
        if episode_keys:
            out["metadata"] = {k: flat[k] if k in present else tf.constant("") for k in episode_keys}
        return out

    return parse


def has_path(info, path: str) -> bool:
    """Whether the nested feature info (`features.get_serialized_info()`) has the key path 'a/b/c'."""
    node = info
    for part in path.split("/"):
        try:
            node = node[part]
        except (KeyError, TypeError):
            return False
    return True


def read_episodes(source: RldsSource, keys, episode_keys=(), **kwargs) -> tf.data.Dataset:
    """Episodes as `{'steps': {key: [T, ...]}, 'episode_id': str, ...}` with only `keys` parsed
    (`read_records` + `make_parse_fn`; keyword arguments go to `read_records`)."""
    return read_records(source, **kwargs).map(
        make_parse_fn(source, keys, episode_keys), num_parallel_calls=tf.data.AUTOTUNE, deterministic=True
    )


def find_corrupt_files(files) -> list[tuple[str, str]]:
    """Scan TFRecord files; return `(file, reason)` for each one that is truncated or corrupt."""
    bad = []
    for f in files:
        try:
            for _ in tf.data.TFRecordDataset(f):
                pass
        except tf.errors.OpError as e:
            bad.append((str(f), e.message.splitlines()[0] if e.message else type(e).__name__))
    return bad
