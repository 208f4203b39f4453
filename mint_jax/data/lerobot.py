"""LeRobot datasets (format v2.0 / v2.1 and v3.0) as a data source: read them without the `lerobot` package, and
convert each one once into an RLDS copy that the rest of the data layer reads like any RLDS dataset.

    ds = open_lerobot("/data/lerobot/libero")           # metadata: info.json, episodes, tasks
    for ep in iter_episodes(ds): ep["data"]["action"]   # numpy [T, ...] per feature, frames uint8 [T, H, W, 3]
    rlds_dir = to_rlds("/data/lerobot/libero")          # the RLDS copy (converted on first use, then reused)

`open_dataset` (dataset.py) calls `rlds_copy`, so `--dataset DIR` and `hf://datasets/OWNER/NAME` take a LeRobot
folder anywhere they take an RLDS one, and everything downstream (the Loader, `mint data inspect|stats`, the
trainers, exact resume, multi-host shares) reads the copy.

The format, as LeRobot's own source writes and reads it (huggingface/lerobot: `datasets/utils.py`,
`dataset_metadata.py`, `lerobot_dataset.py`, `video_utils.py`, `v30/convert_dataset_v21_to_v30.py`):

* `meta/info.json`: `codebase_version` ('v2.0', 'v2.1', 'v3.0'), `fps`, `features` {name: {dtype, shape, names}}
  (dtype 'video' = frames in mp4 files, 'image' = PNG/JPEG bytes in the parquet as a struct {bytes, path},
  else a numpy dtype or 'string'; shape [1] is a scalar column), `data_path` / `video_path` templates,
  `chunks_size`, `splits` ({'train': '0:N'}, episode ranges). Image shapes are [H, W, C] or, with
  `names[0]` 'channel(s)', [C, H, W]; frames are always returned as [H, W, 3].
* v2.x: one parquet per episode (`data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`, chunk =
  index // chunks_size), one mp4 per episode and camera (`videos/chunk-{episode_chunk:03d}/{video_key}/
  episode_{episode_index:06d}.mp4`); `meta/episodes.jsonl` ({episode_index, tasks, length}), `meta/tasks.jsonl`
  ({task_index, task}), `meta/episodes_stats.jsonl` (v2.1) or `meta/stats.json` (v2.0).
* v3.0: multi-episode files `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet` and `videos/{video_key}/
  chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`; `meta/episodes/chunk-*/file-*.parquet` holds one row per
  episode (episode_index, tasks, length, dataset_from_index / dataset_to_index, data/chunk_index, data/file_index,
  videos/<key>/chunk_index, file_index, from_timestamp, to_timestamp, stats/...); `meta/tasks.parquet` is a pandas
  frame indexed by the task string (column `task` when the index is named, `__index_level_0__` when not) with a
  `task_index` column; `meta/stats.json`.
* Frames: LeRobot queries a video at `from_timestamp + timestamp` (the frame's `timestamp` column, i/fps; v2.x
  files start at 0) and takes the decoded frame nearest in presentation time (`pts * time_base`). Here frame i is
  the frame nearest to that time within 0.4 frame periods (LeRobot's reader allows 1e-4 s; the wider window
  accepts re-muxed timestamps and still never picks a neighbour); a video that lacks some of them is an error
  naming the file, the episode and both counts. Language is the task of each frame's `task_index`.

The RLDS copy (`to_rlds`): under the cache folder (`$MINT_CACHE_DIR`, else `$XDG_CACHE_HOME/mint_jax`, else
`~/.cache/mint_jax`), in `lerobot_rlds/<name>-<fingerprint>/1.0.0`; the fingerprint hashes info.json, the episodes
and tasks metadata, the names and sizes of the data/video files and this converter's version, so a changed dataset
gets a new copy and an unchanged one is never converted twice. It is written by `writer.write_rlds` (a temporary
folder, then renamed: never half-written) with a progress bar. Feature names become step paths with '.' -> '/'
(`observation.images.image` -> `observation/images/image`, `observation.state` -> `observation/state`, `action`;
where a name is also the prefix of another one, e.g. `observation.state` beside `observation.state.gripper`, the
longer one keeps the rest joined by '_': `observation/state_gripper`); frames (videos and images) are stored
JPEG-encoded at quality 95, like the RLDS releases' images; every other feature keeps its dtype and its info.json
shape; the language is at `language_instruction`, plus `is_first` / `is_last`; `episode_metadata/file_path` is
`<name>/episode_000012` (what episode filters match) and `episode_metadata/episode_index` the index. Splits are
info.json's episode ranges (else one 'train' split of every episode). Conversion is deterministic, so hosts that
each convert into a local cache read identical copies.

pyarrow, PyAV (`video.py`) and PIL are imported inside the functions that use them.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import hashlib
import io
import json
import logging
import os
import pathlib
import re

import numpy as np

from mint_jax import hub
from mint_jax.data import video, writer
from mint_jax.data._tf import tf, tfds
from mint_jax.errors import DataError
from mint_jax.files import atomic_write_text

log = logging.getLogger(__name__)

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")
CONVERTER_VERSION = 1  # bump when the RLDS copy changes: old copies are then never reused
JPEG_QUALITY = 95
EPISODES_PER_SHARD = 32
RLDS_VERSION = "1.0.0"
_ADDED_KEYS = ("language_instruction", "is_first", "is_last")
_NUMERIC = {"float32", "float64", "float16", "int64", "int32", "int16", "int8", "uint8", "bool"}


@dataclasses.dataclass(frozen=True)
class LeRobotDataset:
    """A LeRobot dataset's metadata: `info` (meta/info.json), `episodes` (one dict per episode, ascending
    `episode_index`: v2.x episodes.jsonl rows, v3.0 meta/episodes rows without stats) and `tasks` {task_index: text}."""

    root: pathlib.Path
    info: dict
    episodes: tuple[dict, ...]
    tasks: dict

    @property
    def version(self) -> str:
        return str(self.info["codebase_version"])

    @property
    def major(self) -> int:
        return int(self.version.lstrip("v").split(".")[0])

    @property
    def fps(self) -> float:
        return float(self.info["fps"])

    @property
    def features(self) -> dict:
        return self.info["features"]

    @property
    def name(self) -> str:
        return dataset_name(self.root)


def is_lerobot_dir(path) -> bool:
    return (pathlib.Path(path) / "meta" / "info.json").is_file()


def dataset_name(root) -> str:
    """The RLDS name of the copy: the folder's name (the repository's for a Hub snapshot folder), as a TFDS name."""
    root = pathlib.Path(os.path.abspath(pathlib.Path(root).expanduser()))
    name = root.name
    if root.parent.name == "snapshots" and root.parent.parent.name.startswith("datasets--"):
        name = root.parent.parent.name.split("--")[-1]
    name = re.sub(r"[^a-z0-9_]+", "_", name.lower()).strip("_") or "lerobot"
    return name if name[0].isalpha() else f"lerobot_{name}"


def open_lerobot(path) -> LeRobotDataset:
    """Read and check the metadata of the LeRobot dataset at `path` (a folder holding meta/info.json)."""
    root = pathlib.Path(path).expanduser()
    info_file = root / "meta" / "info.json"
    try:
        info = json.loads(info_file.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"unreadable LeRobot info.json ({e})", path=str(info_file)) from None
    version = str(info.get("codebase_version", "")) if isinstance(info, dict) else ""
    if version not in SUPPORTED_VERSIONS:
        raise DataError(
            f"unsupported LeRobot codebase_version {version or '(missing)'!r}; mint_jax reads "
            f"{', '.join(SUPPORTED_VERSIONS)} (convert older datasets with LeRobot's converters)",
            path=str(info_file),
            key="codebase_version",
        )
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise DataError("LeRobot info.json lacks this key", path=str(info_file), key=key)
    v3 = version.startswith("v3")
    episodes = _episodes_v3(root) if v3 else _episodes_v2(root)
    tasks = _tasks_v3(root) if v3 else _tasks_v2(root)
    if not episodes:
        raise DataError("empty LeRobot dataset: no episodes in its metadata", path=str(root / "meta"))
    return LeRobotDataset(root, info, tuple(episodes), tasks)


def _jsonl(path: pathlib.Path) -> list[dict]:
    try:
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"unreadable LeRobot metadata ({e})", path=str(path)) from None


def _episodes_v2(root: pathlib.Path) -> list[dict]:
    path = root / "meta" / "episodes.jsonl"
    if not path.is_file():
        raise DataError("LeRobot v2 metadata missing: meta/episodes.jsonl", path=str(path))
    return sorted(_jsonl(path), key=lambda e: int(e["episode_index"]))


def _tasks_v2(root: pathlib.Path) -> dict:
    path = root / "meta" / "tasks.jsonl"
    return {int(t["task_index"]): str(t["task"]) for t in _jsonl(path)} if path.is_file() else {}


def _read_parquet(path: pathlib.Path, columns=None):
    import pyarrow.parquet as pq

    try:
        return pq.read_table(path, columns=columns)
    except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ... for a damaged or truncated file
        raise DataError(f"unreadable parquet file ({type(e).__name__}: {e})", path=str(path)) from None


def _parquet_columns(path: pathlib.Path) -> list[str]:
    import pyarrow.parquet as pq

    try:
        return pq.read_schema(path).names
    except Exception as e:  # ArrowInvalid for a file that is not parquet or is truncated
        raise DataError(f"unreadable parquet file ({type(e).__name__}: {e})", path=str(path)) from None


def _episodes_v3(root: pathlib.Path) -> list[dict]:
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        raise DataError("LeRobot v3 metadata missing: no meta/episodes/chunk-*/file-*.parquet", path=str(root / "meta"))
    rows = []
    for f in files:
        cols = [c for c in _parquet_columns(f) if not c.startswith("stats/")]
        rows += _read_parquet(f, cols).to_pylist()
    for r in rows:
        if "episode_index" not in r:
            raise DataError(
                "episodes metadata without an episode_index column", path=str(files[0]), key="episode_index"
            )
    return sorted(rows, key=lambda e: int(e["episode_index"]))


def _tasks_v3(root: pathlib.Path) -> dict:
    path = root / "meta" / "tasks.parquet"
    if not path.is_file():
        return {}
    table = _read_parquet(path)
    names = table.column_names
    text = next((c for c in ("task", "__index_level_0__") if c in names), None)
    text = text or next((c for c in names if c != "task_index"), None)
    if "task_index" not in names or text is None:
        raise DataError(f"tasks table needs task_index and the task text (columns: {names})", path=str(path))
    return {int(i): str(t) for i, t in zip(table.column("task_index").to_pylist(), table.column(text).to_pylist())}


# ---------------------------------------------------------------------------- files of an episode


def _format(ds: LeRobotDataset, template_key: str, **fields) -> pathlib.Path:
    template = ds.info.get(template_key)
    if not template:
        raise DataError(
            "LeRobot info.json has no path template", path=str(ds.root / "meta" / "info.json"), key=template_key
        )
    try:
        return ds.root / template.format(**fields)
    except (KeyError, IndexError, ValueError) as e:
        raise DataError(
            f"path template {template!r} needs a field this format lacks ({e})",
            path=str(ds.root / "meta" / "info.json"),
            key=template_key,
        ) from None


def data_file(ds: LeRobotDataset, ep: dict) -> pathlib.Path:
    """The parquet file holding episode `ep`'s frames."""
    if ds.major >= 3:
        return _format(ds, "data_path", chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"]))
    index = int(ep["episode_index"])
    chunk = index // int(ds.info.get("chunks_size", 1000))
    return _format(ds, "data_path", episode_chunk=chunk, episode_index=index)


def video_file(ds: LeRobotDataset, ep: dict, key: str) -> tuple[pathlib.Path, float]:
    """(mp4 file, the episode's start time in it, seconds) for camera `key` of episode `ep`."""
    if ds.major >= 3:
        fields = {f: ep.get(f"videos/{key}/{f}") for f in ("chunk_index", "file_index", "from_timestamp")}
        for f, v in fields.items():
            if v is None:
                raise DataError(
                    "episodes metadata lacks this video column",
                    path=str(ds.root / "meta" / "episodes"),
                    key=f"videos/{key}/{f}",
                    episode=str(ep["episode_index"]),
                )
        path = _format(
            ds,
            "video_path",
            video_key=key,
            chunk_index=int(fields["chunk_index"]),
            file_index=int(fields["file_index"]),
        )
        return path, float(fields["from_timestamp"])
    index = int(ep["episode_index"])
    chunk = index // int(ds.info.get("chunks_size", 1000))
    return _format(ds, "video_path", episode_chunk=chunk, episode_index=index, video_key=key), 0.0


# ---------------------------------------------------------------------------- reading episodes


def iter_episodes(ds: LeRobotDataset, episodes=None):
    """Yield each episode (default: all, in index order) as `{'episode_index', 'length', 'tasks', 'language'
    (list[str], per frame), 'data': {feature: numpy [T, ...]}}`; 'video' and 'image' features are uint8
    [T, H, W, 3] frames, scalar features ([1] in info.json) [T, 1], 'string' features lists of str."""
    cache = {}
    for ep in ds.episodes if episodes is None else episodes:
        yield read_episode(ds, ep, cache)


def _columns_to_read(ds: LeRobotDataset) -> list[str]:
    keep = [k for k, f in ds.features.items() if f.get("dtype") != "video" and _storable(f)]
    return keep + [k for k in ("episode_index", "timestamp", "task_index") if k not in keep]


def _storable(feature: dict) -> bool:
    return feature.get("dtype") in _NUMERIC | {"string", "image", "video"}


def _episode_table(ds: LeRobotDataset, ep: dict, cache: dict):
    """The parquet rows of episode `ep` (only the columns features need); the last file read is cached."""
    import pyarrow.compute as pc

    path = data_file(ds, ep)
    index = int(ep["episode_index"])
    if not path.is_file():
        raise DataError("LeRobot data file missing", path=str(path), episode=str(index))
    if cache.get("path") != path:
        present = set(_parquet_columns(path))
        wanted = _columns_to_read(ds)
        for key in wanted:
            if key not in present and key in ds.features:
                raise DataError(
                    f"parquet column missing (info.json declares it; the file has {sorted(present)})",
                    path=str(path),
                    key=key,
                    episode=str(index),
                )
        cache.update(path=path, table=_read_parquet(path, [k for k in wanted if k in present]))
    table = cache["table"]
    if ds.major >= 3:
        if "episode_index" not in table.column_names:
            raise DataError("parquet column missing", path=str(path), key="episode_index", episode=str(index))
        table = table.filter(pc.equal(table.column("episode_index"), index))
    length = ep.get("length")
    if length is not None and table.num_rows != int(length):
        raise DataError(
            f"the parquet holds {table.num_rows} frames of this episode, its metadata says {int(length)}",
            path=str(path),
            episode=str(index),
        )
    return path, table


def read_episode(ds: LeRobotDataset, ep: dict, cache=None) -> dict:
    """One episode (see `iter_episodes`)."""
    path, table = _episode_table(ds, ep, {} if cache is None else cache)
    index, t = int(ep["episode_index"]), table.num_rows
    data = {}
    for key, feature in ds.features.items():
        if not _storable(feature):
            continue
        if feature["dtype"] == "video":
            data[key] = _video_frames(ds, ep, key, _timestamps(ds, table, t))
        elif feature["dtype"] == "image":
            data[key] = _images(ds, table.column(key), feature, path, key, index)
        elif feature["dtype"] == "string":
            data[key] = [str(s) for s in table.column(key).to_pylist()]
        else:
            data[key] = _array(table.column(key), feature, t, path, key, index)
    tasks = list(ep.get("tasks") or [])
    return {
        "episode_index": index,
        "length": t,
        "tasks": tasks,
        "language": _language(ds, table, tasks, path),
        "data": data,
    }


def _timestamps(ds: LeRobotDataset, table, t: int) -> np.ndarray:
    if "timestamp" in table.column_names:
        return np.asarray(table.column("timestamp").to_numpy(), np.float64).reshape(t)
    return np.arange(t) / ds.fps


def _language(ds: LeRobotDataset, table, tasks, path) -> list[str]:
    if "task_index" not in table.column_names:
        return [tasks[0] if tasks else ""] * table.num_rows
    out = []
    for i in table.column("task_index").to_pylist():
        if int(i) not in ds.tasks:
            raise DataError(
                f"task_index {i} is not in the tasks table ({len(ds.tasks)} tasks)", path=str(path), key="task_index"
            )
        out.append(ds.tasks[int(i)])
    return out


def _array(column, feature: dict, t: int, path, key: str, index: int) -> np.ndarray:
    """A parquet column (scalars, or lists nested to any depth) as numpy [T, *shape] of the feature's dtype."""
    import pyarrow as pa

    arr = column.combine_chunks() if hasattr(column, "combine_chunks") else column
    while pa.types.is_list(arr.type) or pa.types.is_large_list(arr.type) or pa.types.is_fixed_size_list(arr.type):
        arr = arr.flatten()
    values = arr.to_numpy(zero_copy_only=False)
    shape = tuple(int(s) for s in feature.get("shape", (1,)))
    if values.size != t * int(np.prod(shape)):
        raise DataError(
            f"{values.size} values for {t} frames of shape {shape} (info.json)",
            path=str(path),
            key=key,
            episode=str(index),
        )
    dtype = "float32" if feature["dtype"] == "float16" else feature["dtype"]
    return values.reshape((t, *shape)).astype(dtype)


def frame_shape(feature: dict, key: str = "") -> tuple[int, int]:
    """(H, W) of an image/video feature: its shape is [H, W, C], or [C, H, W] where names[0] is 'channel(s)'."""
    shape, names = tuple(feature.get("shape", ())), feature.get("names")
    names = names if isinstance(names, (list, tuple)) and names else [""]
    if len(shape) != 3:
        raise DataError(f"image/video feature of shape {list(shape)}: expected [H, W, C] or [C, H, W]", key=key)
    return (shape[1], shape[2]) if str(names[0]).startswith("channel") else (shape[0], shape[1])


def _check_frames(frames, feature: dict, path, key: str, index: int):
    want = frame_shape(feature)
    if frames.shape[1:3] != want:
        raise DataError(
            f"frames are {frames.shape[1]}x{frames.shape[2]}, info.json says {want[0]}x{want[1]} "
            f"(shape {list(feature['shape'])})",
            path=str(path),
            key=key,
            episode=str(index),
        )
    return frames


def _video_frames(ds: LeRobotDataset, ep: dict, key: str, timestamps) -> np.ndarray:
    import av

    path, start = video_file(ds, ep, key)
    index = int(ep["episode_index"])
    if not path.is_file():
        raise DataError("video file missing", path=str(path), key=key, episode=str(index))
    times = start + np.asarray(timestamps, np.float64)
    try:
        frames, found = video.decode_frames(path, times, tolerance_s=0.4 / ds.fps)
    except (av.error.FFmpegError, OSError, IndexError) as e:  # IndexError: no video stream
        raise DataError(
            f"cannot decode video ({type(e).__name__}: {e})", path=str(path), key=key, episode=str(index)
        ) from None
    if not found.all():
        miss = int(np.argmin(found))
        raise DataError(
            f"frame-count mismatch: the video has {int(found.sum())} of the episode's {len(times)} frames "
            f"(first missing: frame {miss} at {times[miss]:.3f} s)",
            path=str(path),
            key=key,
            episode=str(index),
        )
    return _check_frames(frames, ds.features[key], path, key, index)


def _images(ds: LeRobotDataset, column, feature: dict, path, key: str, index: int) -> np.ndarray:
    """An 'image' column (struct {bytes, path} per frame, HF datasets' Image) decoded to uint8 [T, H, W, 3]."""
    from PIL import Image

    arr = column.combine_chunks()
    frames = []
    for i, cell in enumerate(arr.to_pylist()):
        cell = cell if isinstance(cell, dict) else {"bytes": cell}
        data = cell.get("bytes")
        if data is None and cell.get("path"):
            file = ds.root / cell["path"]
            if not file.is_file():
                raise DataError(f"image of frame {i} missing: {file}", path=str(path), key=key, episode=str(index))
            data = file.read_bytes()
        if data is None:
            raise DataError(f"frame {i} has no image bytes or path", path=str(path), key=key, episode=str(index))
        try:
            frames.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
        except Exception as e:  # PIL.UnidentifiedImageError, OSError for truncated data
            raise DataError(
                f"frame {i}: undecodable image ({type(e).__name__})", path=str(path), key=key, episode=str(index)
            ) from None
    h, w = frame_shape(feature)
    out = np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)
    return _check_frames(out, feature, path, key, index)


# ---------------------------------------------------------------------------- the RLDS copy


def rlds_keys(names) -> dict:
    """LeRobot feature name -> RLDS step path: '.' -> '/', except that where a name is another's prefix, the longer
    one joins its parts from the shorter one's last on with '_' (`observation.state.gripper` beside `observation.state`
    -> `observation/state_gripper`)."""
    names = list(names)
    out = {}
    for name in names:
        parts = name.split(".")
        for i in range(1, len(parts)):
            if ".".join(parts[:i]) in names:  # a leaf already: it and the rest become one part
                parts = parts[: i - 1] + ["_".join(parts[i - 1 :])]
                break
        out[name] = "/".join(parts)
    dup = [p for p in set(out.values()) if list(out.values()).count(p) > 1]
    if dup:
        raise DataError(f"feature names {sorted(k for k, p in out.items() if p in dup)} map to one RLDS key {dup}")
    return out


def _features(ds: LeRobotDataset, keys: dict):
    F = tfds.features
    steps = {}
    for name, path in keys.items():
        f = ds.features[name]
        if f["dtype"] in ("video", "image"):
            feature = F.Image(shape=(*frame_shape(f, name), 3), dtype=np.uint8, encoding_format="jpeg")
        elif f["dtype"] == "string":
            feature = F.Text()
        else:
            dtype = np.float32 if f["dtype"] == "float16" else np.dtype(f["dtype"])
            feature = F.Tensor(shape=tuple(int(s) for s in f["shape"]), dtype=dtype)
        _put(steps, path, feature)
    steps.update(language_instruction=F.Text(), is_first=F.Scalar(np.bool_), is_last=F.Scalar(np.bool_))
    nested = _nest(steps, lambda d: F.FeaturesDict(d))
    meta = F.FeaturesDict({"file_path": F.Text(), "episode_index": F.Scalar(np.int64)})
    return F.FeaturesDict({"steps": F.Dataset(nested), "episode_metadata": meta})


def _put(tree: dict, path: str, value):
    *parents, leaf = path.split("/")
    for p in parents:
        tree = tree.setdefault(p, {})
    tree[leaf] = value


def _nest(tree: dict, wrap):
    return {k: wrap(_nest(v, wrap)) if isinstance(v, dict) else v for k, v in tree.items()}


def _jpeg(frames_THWC) -> list[bytes]:
    return [tf.io.encode_jpeg(f, quality=JPEG_QUALITY).numpy() for f in frames_THWC]


def _rlds_episode(ds: LeRobotDataset, episode: dict, keys: dict, name: str) -> dict:
    steps = {}
    for feature, path in keys.items():
        value = episode["data"][feature]
        _put(steps, path, _jpeg(value) if ds.features[feature]["dtype"] in ("video", "image") else value)
    t, index = episode["length"], episode["episode_index"]
    steps.update(language_instruction=episode["language"], is_first=np.arange(t) == 0, is_last=np.arange(t) == t - 1)
    meta = {"file_path": f"{name}/episode_{index:06d}", "episode_index": index}
    return {"steps": steps, "episode_metadata": meta}


class _LazyEpisodes(collections.abc.Sequence):
    """The RLDS episodes of some LeRobot episodes, read and converted when `write_rlds` iterates a slice."""

    def __init__(self, ds, rows, keys, name, bar):
        self.ds, self.rows, self.keys, self.name, self.bar = ds, list(rows), keys, name, bar

    def __len__(self):
        return len(self.rows)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return self._convert(self.rows[i])
        return next(self._convert([self.rows[i]]))

    def _convert(self, rows):
        for ep in iter_episodes(self.ds, rows):
            yield _rlds_episode(self.ds, ep, self.keys, self.name)
            self.bar.update(1)


def _splits(ds: LeRobotDataset) -> dict:
    """{split: [episode rows]} from info.json's 'splits' (episode ranges 'a:b'); else all episodes as 'train'."""
    splits = ds.info.get("splits") or {}
    out = {}
    if ds.info.get("split_unit", "episode") == "episode":
        for split, spec in splits.items():
            m = re.fullmatch(r"\s*(\d+)\s*:\s*(\d+)\s*", str(spec))
            if not m:
                out = {}
                break
            a, b = int(m[1]), int(m[2])
            rows = [e for e in ds.episodes if a <= int(e["episode_index"]) < b]
            if rows:
                out[split] = rows
    return out or {"train": list(ds.episodes)}


def fingerprint(ds: LeRobotDataset) -> str:
    """16 hex digits over info.json, the episodes and tasks metadata, the data/video files' names and sizes and
    the converter's version (`CONVERTER_VERSION`, `JPEG_QUALITY`)."""
    h = hashlib.sha256(f"mint_jax lerobot->rlds {CONVERTER_VERSION} jpeg {JPEG_QUALITY}\n".encode())
    meta = ds.root / "meta"
    for f in [meta / n for n in ("info.json", "episodes.jsonl", "tasks.jsonl", "tasks.parquet")] + sorted(
        (meta / "episodes").glob("*/*.parquet")
    ):
        if f.is_file():
            h.update(f"{f.relative_to(ds.root)}\n".encode() + f.read_bytes())
    for folder in ("data", "videos", "images"):
        for f in sorted((ds.root / folder).rglob("*")):
            if f.is_file():
                h.update(f"{f.relative_to(ds.root)}\t{f.stat().st_size}\n".encode())
    return h.hexdigest()[:16]


def cache_dir() -> pathlib.Path:
    """`$MINT_CACHE_DIR`, else `$XDG_CACHE_HOME/mint_jax`, else `~/.cache/mint_jax` (read at each call)."""
    if os.environ.get("MINT_CACHE_DIR"):
        return pathlib.Path(os.environ["MINT_CACHE_DIR"]).expanduser()
    return pathlib.Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "mint_jax"


def to_rlds(path, *, progress: bool = True) -> pathlib.Path:
    """The version folder of the RLDS copy of the LeRobot dataset at `path`: converted now if there is none."""
    ds = open_lerobot(path)
    fp = fingerprint(ds)
    root = cache_dir() / "lerobot_rlds" / f"{ds.name}-{fp}"
    final = root / RLDS_VERSION
    if (final / "dataset_info.json").is_file():
        return final
    try:
        _convert(ds, root, fp, progress=progress)
    except OSError as e:  # also FileExistsError / "directory not empty": another process wrote the same copy first
        if not (final / "dataset_info.json").is_file():
            raise DataError(
                f"cannot write the RLDS copy ({type(e).__name__}: {e}); set MINT_CACHE_DIR to a writable folder",
                path=str(root),
            ) from None
    return final


def _convert(ds: LeRobotDataset, root: pathlib.Path, fp: str, *, progress: bool) -> pathlib.Path:
    from tqdm.auto import tqdm

    skipped = [k for k, f in ds.features.items() if not _storable(f)]
    if skipped:
        log.warning("%s: features of unsupported dtypes are not converted: %s", ds.root, skipped)
    keys = rlds_keys(k for k, f in ds.features.items() if _storable(f))
    clash = sorted(k for k, p in keys.items() if p in _ADDED_KEYS)
    if clash:
        raise DataError(
            f"feature name(s) {clash} clash with the RLDS keys the copy adds {_ADDED_KEYS}", path=str(ds.root)
        )
    splits = _splits(ds)
    desc = f"LeRobot {ds.version} -> RLDS {ds.name}"
    with tqdm(total=sum(map(len, splits.values())), desc=desc, unit="ep", disable=not progress) as bar:
        lazy = {s: _LazyEpisodes(ds, rows, keys, ds.name, bar) for s, rows in splits.items()}
        shards = max(1, -(-max(map(len, splits.values())) // EPISODES_PER_SHARD))
        final = writer.write_rlds(root, ds.name, _features(ds, keys), lazy, num_shards=shards, version=RLDS_VERSION)
    source = {"source": str(ds.root.resolve()), "codebase_version": ds.version, "fingerprint": fp}
    atomic_write_text(root / "lerobot_source.json", json.dumps(source, indent=1))
    log.info("converted %s (LeRobot %s) to RLDS at %s", ds.root, ds.version, final)
    return final


def rlds_copy(path):
    """What `open_rlds` should open for `path`: the RLDS copy of a LeRobot folder (or `hf://` dataset), converted on
    first use; any other path as it is."""
    local = hub.resolve(path) if hub.is_hub(path) else path
    if isinstance(local, (str, os.PathLike)) and is_lerobot_dir(pathlib.Path(local).expanduser()):
        return to_rlds(local)
    return local
