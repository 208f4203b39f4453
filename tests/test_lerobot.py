"""LeRobot datasets (format v2.1 and v3.0) through mint_jax's data layer (`mint_jax/data/lerobot.py`).

The datasets are written here by an independent writer (pyarrow, PyAV and PIL directly, nothing from mint_jax)
laid out as LeRobot writes them: `meta/info.json`, v2.1's `episodes.jsonl` / `tasks.jsonl` / `episodes_stats.jsonl`
and one parquet + one mp4 per episode and camera, v3.0's `meta/episodes/chunk-000/file-000.parquet`,
`tasks.parquet`, `stats.json` and multi-episode parquet and mp4 files (the episodes of a camera spread over two
files, so `file_index` and `from_timestamp` matter). Three episodes of 12, 17 and 9 frames, two 64x64 cameras, an
8-D state and a 7-D action with LIBERO's gripper (-1 open / +1 close). Read back through `open_dataset`,
`canonical_episodes` and the `Loader`: states and actions exact, language from the tasks table, frames within the
codec tolerance below, episode filters on `<name>/episode_000012`, the RLDS copy made once and reused.

Codec tolerance, measured (64x64 frames: smooth colours and a grey block that jumps every frame, so neighbouring
frames differ by a mean absolute error of ~39): mean absolute error per pixel and channel (0-255) of each frame
mint_jax yields through `canonical_episodes` (decoded from the mp4, stored as JPEG q95, decoded again) against the
frame written, mean / worst frame: H.264 (libx264 crf 18, yuv420p) 3.2 / 3.6, AV1 (libsvtav1 crf 30, LeRobot's
default codec) 3.6 / 4.3, PNG frames in the parquet ('image' features: the JPEG alone) 2.1 / 2.4. Asserted per
frame: below 6 (video) and 3.5 (image), so a neighbouring frame in its place fails. `iter_episodes` (no JPEG):
the codec alone, 3.0-3.5 for the videos and exact for PNG.
"""

import io
import json
import os
import shutil

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from mint_jax.data import DataConfig, DatasetSpec, Loader, lerobot, open_dataset
from mint_jax.data._tf import tf
from mint_jax.data.dataset import canonical_episodes, iterate_numpy
from mint_jax.errors import DataError

FPS = 10
H = W = 64
CAMS = ("observation.images.image", "observation.images.image2")
LENGTHS = (12, 17, 9)
TASKS = ("put the bowl on the plate", "open the top drawer")
EPISODE_TASK = (0, 1, 0)
VIDEO_MAE, IMAGE_MAE = 6.0, 3.5


# ---------------------------------------------------------------------------- the independent writer


def _frames(ep: int, cam: int, t: int) -> np.ndarray:
    """Smooth colours (little codec error) with a grey block that jumps every frame (neighbours differ a lot)."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    base = np.stack(
        [
            128 + 90 * np.sin(x / 9 + ep),
            128 + 90 * np.cos(y / 11 + cam),
            128 + 60 * np.sin((x + y) / 14 + ep + cam),
        ],
        axis=-1,
    )
    out = np.zeros((t, H, W, 3), np.uint8)
    for i in range(t):
        img = base + (i * 17 % 60) - 30
        r, c = (i * 7 + cam * 5) % 44, (i * 13 + ep * 3) % 44
        img[r : r + 20, c : c + 20] = 235
        out[i] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def _episodes():
    """The source episodes: {state, action, language, frames {cam: [T, H, W, 3]}} per episode index."""
    eps = []
    for e, t in enumerate(LENGTHS):
        rng = np.random.default_rng(100 + e)
        action = rng.normal(size=(t, 7)).astype(np.float32)
        action[:, 6] = np.where(np.arange(t) < t // 2, -1.0, 1.0)
        eps.append(
            {
                "state": rng.normal(size=(t, 8)).astype(np.float32),
                "action": action,
                "task_index": EPISODE_TASK[e],
                "language": TASKS[EPISODE_TASK[e]],
                "frames": {cam: _frames(e, c, t) for c, cam in enumerate(CAMS)},
            }
        )
    return eps


def _png(img) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _table(eps, indices, *, image: bool, drop=()):
    """The parquet rows of episodes `indices` as LeRobot (HF datasets) stores them."""
    cols = {k: [] for k in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index")}
    cols["task_index"], imgs = [], {cam: [] for cam in CAMS}
    start = sum(LENGTHS[: indices[0]])
    for e in indices:
        ep, t = eps[e], LENGTHS[e]
        cols["observation.state"] += ep["state"].tolist()
        cols["action"] += ep["action"].tolist()
        cols["timestamp"] += (np.arange(t) / FPS).astype(np.float32).tolist()
        cols["frame_index"] += list(range(t))
        cols["episode_index"] += [e] * t
        cols["task_index"] += [ep["task_index"]] * t
        for cam in CAMS if image else ():
            imgs[cam] += [{"bytes": _png(f), "path": f"frame_{i:06d}.png"} for i, f in enumerate(ep["frames"][cam])]
    cols["index"] = list(range(start, start + len(cols["frame_index"])))
    types = {
        "observation.state": pa.list_(pa.float32(), 8),  # HF Sequence(length=8): a fixed-size list
        "action": pa.list_(pa.float32()),  # a variable-size list reads the same
        "timestamp": pa.float32(),
    }
    arrays = {k: pa.array(v, type=types.get(k, pa.int64())) for k, v in cols.items()}
    if image:
        struct = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
        arrays.update({cam: pa.array(imgs[cam], type=struct) for cam in CAMS})
    return pa.table({k: v for k, v in arrays.items() if k not in drop})


def _mp4(path, frames, codec: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    opts = {"crf": "30", "g": "2", "preset": "12"} if codec == "libsvtav1" else {"crf": "18", "g": "2"}
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1's banner to stderr at every encoder: errors only
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=FPS, options=opts)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        for f in frames:
            c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        c.mux(s.encode())


def _info(version: str, *, image: bool) -> dict:
    cam = {
        "dtype": "image" if image else "video",
        "shape": [H, W, 3],
        "names": ["height", "width", "channel"],
    }
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}  # noqa: E731
    v3 = version == "v3.0"
    return {
        "codebase_version": version,
        "robot_type": "panda",
        "total_episodes": len(LENGTHS),
        "total_frames": sum(LENGTHS),
        "total_tasks": len(TASKS),
        "chunks_size": 1000,
        "fps": FPS,
        "splits": {"train": f"0:{len(LENGTHS)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        if v3
        else "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": None
        if image
        else "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        if v3
        else "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        "features": {
            **{c: cam for c in CAMS},
            "observation.state": {"dtype": "float32", "shape": [8], "names": ["state"]},
            "action": {"dtype": "float32", "shape": [7], "names": ["actions"]},
            "timestamp": scalar("float32"),
            **{k: scalar("int64") for k in ("frame_index", "episode_index", "index", "task_index")},
        },
    }


def _stats(ep) -> dict:
    return {k: {"min": ep[k].min(0).tolist(), "max": ep[k].max(0).tolist()} for k in ("state", "action")}


def write_v21(root, *, image=False, codec="libx264", drop=()):
    eps = _episodes()
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(_info("v2.1", image=image), indent=2))
    lines = lambda rows: "".join(json.dumps(r) + "\n" for r in rows)  # noqa: E731
    (root / "meta" / "tasks.jsonl").write_text(lines({"task_index": i, "task": t} for i, t in enumerate(TASKS)))
    (root / "meta" / "episodes.jsonl").write_text(
        lines({"episode_index": e, "tasks": [ep["language"]], "length": LENGTHS[e]} for e, ep in enumerate(eps))
    )
    (root / "meta" / "episodes_stats.jsonl").write_text(
        lines({"episode_index": e, "stats": _stats(ep)} for e, ep in enumerate(eps))
    )
    for e, ep in enumerate(eps):
        f = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
        f.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table(eps, [e], image=image, drop=drop), f)
        for cam in CAMS if not image else ():
            _mp4(root / "videos" / "chunk-000" / cam / f"episode_{e:06d}.mp4", ep["frames"][cam], codec)
    return eps


# v3.0: which episodes each data / video file holds (camera image2 spread over two files)
V3_DATA = {0: (0, 1), 1: (2,)}
V3_VIDEO = {CAMS[0]: {0: (0, 1, 2)}, CAMS[1]: {0: (0,), 1: (1, 2)}}


def write_v30(root, *, image=False, codec="libsvtav1", short=None, task_column="task"):
    """`short`: (camera, frames) the last episode's video of that camera lacks."""
    eps = _episodes()
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(_info("v3.0", image=image), indent=2))
    pq.write_table(
        pa.table({"task_index": pa.array(range(len(TASKS)), pa.int64()), task_column: list(TASKS)}),
        root / "meta" / "tasks.parquet",
    )
    (root / "meta" / "stats.json").write_text(json.dumps(_stats(eps[0])))
    rows = [
        {"episode_index": e, "tasks": [ep["language"]], "length": LENGTHS[e], "meta/episodes/chunk_index": 0}
        for e, ep in enumerate(eps)
    ]
    start = 0
    for file, idx in V3_DATA.items():
        f = root / "data" / "chunk-000" / f"file-{file:03d}.parquet"
        f.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(_table(eps, list(idx), image=image), f)
        for e in idx:
            rows[e].update({"data/chunk_index": 0, "data/file_index": file, "dataset_from_index": start})
            start += LENGTHS[e]
            rows[e]["dataset_to_index"] = start
    for cam, files in V3_VIDEO.items() if not image else ():
        for file, idx in files.items():
            frames, t = [], 0
            for e in idx:
                f = eps[e]["frames"][cam]
                if short and short[0] == cam and e == idx[-1] == len(LENGTHS) - 1:
                    f = f[: -short[1]]
                frames.append(f)
                rows[e].update(
                    {
                        f"videos/{cam}/chunk_index": 0,
                        f"videos/{cam}/file_index": file,
                        f"videos/{cam}/from_timestamp": t / FPS,
                        f"videos/{cam}/to_timestamp": (t + LENGTHS[e]) / FPS,
                    }
                )
                t += LENGTHS[e]
            _mp4(root / "videos" / cam / "chunk-000" / f"file-{file:03d}.mp4", np.concatenate(frames), codec)
    for r in rows:
        r["stats/action/min"] = [-1.0] * 7  # stats columns: never read
    pq.write_table(pa.Table.from_pylist(rows), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    return eps


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("mint_cache")


@pytest.fixture(autouse=True)
def _cache(cache_dir, monkeypatch):
    monkeypatch.setenv("MINT_CACHE_DIR", str(cache_dir))


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """{variant: (folder, source episodes)}: v2.1 (H.264), v3.0 (AV1), v3.0 with PNG 'image' features."""
    root = tmp_path_factory.mktemp("lerobot")
    return {
        "v2.1": (root / "v21" / "libero", write_v21(root / "v21" / "libero")),
        "v3.0": (root / "v30" / "libero", write_v30(root / "v30" / "libero")),
        "v3.0-image": (
            root / "v30img" / "libero",
            write_v30(root / "v30img" / "libero", image=True, task_column="__index_level_0__"),
        ),
    }


def _canonical(path, **spec):
    d = open_dataset(DatasetSpec(str(path), **spec))
    return d, list(iterate_numpy(canonical_episodes(d, with_images=True), d.source.files, d.source.directory))


def _mae(a, b) -> float:
    """The largest per-frame mean absolute error of frames `a` against `b` ([..., H, W, 3])."""
    err = np.abs(a.astype(np.float64) - b.astype(np.float64)).reshape(-1, H * W * 3)
    return float(err.mean(axis=1).max())


def _jpegs(values) -> np.ndarray:
    return np.stack([tf.io.decode_jpeg(v, channels=3).numpy() for v in values])


def _canonical_actions(action):
    return np.concatenate([action[:, :6], (1.0 - action[:, 6:]) / 2.0], axis=1)


# ---------------------------------------------------------------------------- reading back


@pytest.mark.parametrize("variant", ["v2.1", "v3.0", "v3.0-image"])
def test_read_back_exact_state_actions_language_and_frames_within_tolerance(datasets, variant):
    path, source = datasets[variant]
    d, eps = _canonical(path)
    assert d.layout.name == "lerobot_libero" and d.state_dim == 8 and d.source.num_episodes == 3
    assert [len(ep["actions"]) for ep in eps] == list(LENGTHS)
    limit = IMAGE_MAE if variant.endswith("image") else VIDEO_MAE
    for ep, src in zip(eps, source):
        np.testing.assert_array_equal(ep["state"], src["state"])
        np.testing.assert_array_equal(ep["actions"], _canonical_actions(src["action"]))
        assert {s.decode() for s in ep["language"]} == {src["language"]}
        for cam, key in (("primary", CAMS[0]), ("wrist", CAMS[1])):
            frames = _jpegs(ep["images"][cam])
            assert frames.shape == (len(src["state"]), H, W, 3)
            assert _mae(frames, src["frames"][key]) < limit, (variant, cam, _mae(frames, src["frames"][key]))


def test_the_reader_api_returns_numpy_episodes(datasets):
    path, source = datasets["v3.0"]
    ds = lerobot.open_lerobot(path)
    assert ds.version == "v3.0" and ds.tasks == dict(enumerate(TASKS)) and "stats/action/min" not in ds.episodes[0]
    for ep, src in zip(lerobot.iter_episodes(ds), source):
        np.testing.assert_array_equal(ep["data"]["observation.state"], src["state"])
        np.testing.assert_array_equal(ep["data"]["action"], src["action"])
        assert ep["data"]["timestamp"].shape == (ep["length"], 1) and ep["language"] == [src["language"]] * ep["length"]
        for cam in CAMS:
            assert ep["data"][cam].dtype == np.uint8 and _mae(ep["data"][cam], src["frames"][cam]) < VIDEO_MAE
    img = next(lerobot.iter_episodes(lerobot.open_lerobot(datasets["v3.0-image"][0])))
    np.testing.assert_array_equal(img["data"][CAMS[1]], source[0]["frames"][CAMS[1]])  # PNG: lossless


def test_loader_batches_hold_the_episodes(datasets):
    path, source = datasets["v2.1"]
    cfg = DataConfig(
        datasets=(DatasetSpec(str(path)),),
        horizon=4,
        batch_size=8,
        normalization="none",
        shuffle=False,
        repeat=False,
        image_size=(H, W),
    )
    where = {s.tobytes(): (e, t) for e, src in enumerate(source) for t, s in enumerate(src["state"])}
    seen = set()
    for batch in Loader(cfg, process_index=0, process_count=1):
        for i, state in enumerate(batch["state"]):
            e, t = where[state.tobytes()]
            seen.add((e, t))
            assert batch["step"][i] == t and batch["episode_length"][i] == LENGTHS[e]
            want = _canonical_actions(source[e]["action"])[t : t + 4]
            np.testing.assert_array_equal(batch["actions"][i][: len(want)], want)
            assert batch["language"][i].decode() == source[e]["language"]
            assert _mae(batch["images"]["wrist"][i], source[e]["frames"][CAMS[1]][t]) < VIDEO_MAE
    assert len(seen) == sum(LENGTHS)


def test_episode_filters_match_the_episode_index(datasets):
    path, source = datasets["v3.0"]
    _, eps = _canonical(path, include=(r"/episode_000001$",))
    assert len(eps) == 1 and len(eps[0]["actions"]) == LENGTHS[1]
    np.testing.assert_array_equal(eps[0]["state"], source[1]["state"])
    _, eps = _canonical(path, exclude=(r"episode_000000",))
    assert [len(ep["actions"]) for ep in eps] == list(LENGTHS[1:])


def test_the_generic_layout_reads_any_naming(datasets):
    path, source = datasets["v2.1"]
    keys = {"action": "action", "state": "observation/state", "image.primary": "observation/images/image"}
    d, eps = _canonical(path, layout="generic", keys=keys, gripper_open=-1.0, gripper_closed=1.0)
    assert d.layout.name == "generic" and list(eps[0]["images"]) == ["primary"]
    np.testing.assert_array_equal(eps[2]["actions"], _canonical_actions(source[2]["action"]))


def test_the_copy_is_made_once_and_reused(datasets, tmp_path, monkeypatch, cache_dir):
    path, _ = datasets["v2.1"]
    first = open_dataset(str(path)).source.directory
    assert first.parent.parent == cache_dir / "lerobot_rlds" and first.parent.name.startswith("libero-")
    calls = []
    real = lerobot._convert
    monkeypatch.setattr(lerobot, "_convert", lambda *a, **k: calls.append(a) or real(*a, **k))
    assert open_dataset(str(path)).source.directory == first and not calls
    copy = tmp_path / "elsewhere" / "libero"
    shutil.copytree(path, copy)  # same content, same name: the same copy
    assert open_dataset(str(copy)).source.directory == first and not calls
    info = json.loads((copy / "meta" / "info.json").read_text())
    (copy / "meta" / "info.json").write_text(json.dumps({**info, "robot_type": "franka"}))
    changed = open_dataset(str(copy)).source.directory
    assert changed != first and len(calls) == 1 and (changed / "dataset_info.json").is_file()
    src = json.loads((changed.parent / "lerobot_source.json").read_text())
    assert src["codebase_version"] == "v2.1" and src["source"] == str(copy.resolve())


def test_hf_dataset_paths_take_a_lerobot_dataset(datasets, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    repo = tmp_path / "hf" / "hub" / "datasets--someone--libero"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text("0" * 40)
    shutil.copytree(datasets["v3.0"][0], repo / "snapshots" / ("0" * 40))
    d = open_dataset("hf://datasets/someone/libero")
    assert d.name == "libero" and d.source.num_episodes == 3 and d.layout.name == "lerobot_libero"


OPENPI_NAMES = {CAMS[0]: "image", CAMS[1]: "wrist_image", "observation.state": "state", "action": "actions"}


def test_openpi_naming_is_detected(tmp_path):
    """openpi's physical-intelligence/libero: v2.1, PNG `image` features `image` / `wrist_image`, `state`, `actions`."""
    root = tmp_path / "libero"
    source = write_v21(root, image=True)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["features"] = {OPENPI_NAMES.get(k, k): v for k, v in info["features"].items()}
    (root / "meta" / "info.json").write_text(json.dumps(info))
    for f in (root / "data").rglob("*.parquet"):
        t = pq.read_table(f)
        pq.write_table(t.rename_columns([OPENPI_NAMES.get(c, c) for c in t.column_names]), f)
    d, eps = _canonical(root)
    assert d.layout.name == "lerobot_libero_openpi" and sorted(eps[0]["images"]) == ["primary", "wrist"]
    for ep, src in zip(eps, source):
        np.testing.assert_array_equal(ep["actions"], _canonical_actions(src["action"]))
        assert _mae(_jpegs(ep["images"]["wrist"]), src["frames"][CAMS[1]]) < IMAGE_MAE


def test_feature_names_to_rlds_keys():
    keys = lerobot.rlds_keys(["observation.state", "observation.state.gripper", "a", "a.b", "observation.images.x"])
    assert keys == {
        "observation.state": "observation/state",
        "observation.state.gripper": "observation/state_gripper",
        "a": "a",
        "a.b": "a_b",
        "observation.images.x": "observation/images/x",
    }
    with pytest.raises(DataError, match="map to one RLDS key"):
        lerobot.rlds_keys(["s", "s.g", "s_g"])


# ---------------------------------------------------------------------------- bad input


def _no_copy_of(name: str, cache_dir):
    assert not list((cache_dir / "lerobot_rlds").glob(f"{name}-*/1.0.0")), "a copy was left behind"
    assert not list((cache_dir / "lerobot_rlds").glob(f"{name}-*/.*tmp*")), "a temporary folder was left behind"


def test_a_missing_video_names_the_file_and_the_episode(tmp_path, cache_dir):
    root = tmp_path / "missing_video"
    write_v21(root)
    gone = root / "videos" / "chunk-000" / CAMS[1] / "episode_000001.mp4"
    gone.unlink()
    with pytest.raises(DataError, match="video file missing") as e:
        open_dataset(str(root))
    assert str(gone) in str(e.value) and "episode 1" in str(e.value) and CAMS[1] in str(e.value)
    _no_copy_of("missing_video", cache_dir)


def test_a_short_video_names_the_file_the_episode_and_both_counts(tmp_path, cache_dir):
    root = tmp_path / "short_video"
    write_v30(root, codec="libx264", short=(CAMS[1], 3))
    with pytest.raises(DataError, match="frame-count mismatch") as e:
        open_dataset(str(root))
    msg = str(e.value)
    assert str(root / "videos" / CAMS[1] / "chunk-000" / "file-001.mp4") in msg and "episode 2" in msg
    assert f"the video has {LENGTHS[2] - 3} of the episode's {LENGTHS[2]} frames" in msg
    _no_copy_of("short_video", cache_dir)


def test_an_unsupported_codebase_version_is_named(tmp_path):
    root = tmp_path / "old"
    write_v21(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    (root / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    with pytest.raises(DataError, match=r"unsupported LeRobot codebase_version 'v1.6'.*v2.0, v2.1, v3.0"):
        open_dataset(str(root))


def test_a_missing_parquet_column_names_the_key(tmp_path, cache_dir):
    root = tmp_path / "no_state"
    write_v21(root, drop=("observation.state",))
    with pytest.raises(DataError, match="parquet column missing") as e:
        open_dataset(str(root))
    assert "key 'observation.state'" in str(e.value) and "episode_000000.parquet" in str(e.value)
    _no_copy_of("no_state", cache_dir)


def test_an_unwritable_cache_is_named(datasets, tmp_path, monkeypatch):
    (tmp_path / "a_file").write_text("")
    monkeypatch.setenv("MINT_CACHE_DIR", str(tmp_path / "a_file"))
    with pytest.raises(DataError, match=r"a_file/lerobot_rlds/libero-.*cannot write the RLDS copy.*MINT_CACHE_DIR"):
        open_dataset(str(datasets["v2.1"][0]))


def test_a_folder_that_is_neither_names_both_formats(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match=r"no meta/info.json.*LeRobot dataset \(meta/info.json with codebase_version"):
        open_dataset(str(tmp_path / "empty"))


# ---------------------------------------------------------------------------- the CLI


def test_mint_data_inspect_and_stats(datasets, tmp_path, capsys):
    from mint_jax.cli import main

    path, source = datasets["v3.0"]
    assert main(["data", "inspect", "--dataset", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["num_episodes"] == 3 and info["num_steps"] == sum(LENGTHS) and info["layout"] == "lerobot_libero"
    assert info["features"]["steps/observation/images/image"]["encoding"] == "jpeg"
    assert set(info["sample_instructions"]) == set(TASKS)
    out = tmp_path / "norm_stats.json"
    assert main(["data", "stats", "--dataset", str(path), "--out", str(out)]) == 0
    stats = json.loads(out.read_text())
    assert f"{sum(LENGTHS)} frames" in capsys.readouterr().out and stats["norm_stats"]["state"]["mean"]
    states = np.concatenate([s["state"] for s in source])
    np.testing.assert_allclose(stats["norm_stats"]["state"]["mean"], states.mean(0), rtol=1e-5, atol=1e-6)
    bad = tmp_path / "bad"
    write_v21(bad)
    (bad / "videos" / "chunk-000" / CAMS[0] / "episode_000002.mp4").unlink()
    assert main(["data", "stats", "--dataset", str(bad), "--out", str(tmp_path / "x.json")]) == 2
    assert "video file missing" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
