"""Data-loader throughput: mint_jax's `Loader` against a plain, hand-written tf.data pipeline.

What it measures
    Frames per second (one frame = one training example: state, an H=16 action chunk, its pad
    mask, the language string and, when decoded, two 224x224 uint8 images) delivered to Python
    through `.as_numpy_iterator()` -- what a trainer consumes -- for four cases:

        bridge / actions_only     Bridge fixture, DataConfig(actions_only=True)
        bridge / decoded_224      Bridge fixture, cameras ('primary', 'wrist') decoded to 224x224
        libero / actions_only     LIBERO-10 fixture (libero_10_no_noops), actions only
        libero / decoded_224      LIBERO-10 fixture, cameras decoded to 224x224

    Each case runs two pipelines over the same TFRecord files with the same normalisation
    statistics (computed once with `mint_jax.data.stats.compute_norm_stats`):

    * mint:     `mint_jax.data.pipeline.Loader` with every transform on (shuffle, repeat, quantile
                normalisation, horizon 16, short_episodes='pad').
    * baseline: written here, independently of mint_jax: TFRecordDataset with interleaved parallel
                reads, `tf.io.parse_single_example` with a hand-written spec of the flattened RLDS
                keys, gripper conversion (Bridge: drop the null last step, binarise >0.95 / <0.05
                with in-between values taking the next definite one; LIBERO: g = (1 - raw) / 2),
                action chunking with 'hold' padding, quantile normalisation (clipped, gripper dim
                untouched), unbatch to frames, shuffle (JPEG bytes), decode_jpeg + bilinear
                antialiased resize to 224 (primary/wrist = image_0/image_3 for Bridge,
                image/wrist_image for LIBERO), an all-zero-view mask, batch, prefetch; and
                per frame the dataset name, `<file>__<record>` episode id, step and episode
                length (record index by `scan`).

    * baseline_minimal: the same baseline without the id fields (dataset, episode_id, step,
                episode_length), i.e. less output than mint delivers; reported for transparency
                (`ratio_vs_minimal`). The goal's `ratio` is against `baseline`, which produces
                every field mint's batches have, each the plain way (one tensor per field).

    Before timing, mint and baseline are run once unshuffled and their frames compared (`outputs_match`
    in the JSON), so the baseline is known to do the same work.

Measurement
    For each (case, pipeline) and each of `--repeats` rounds (the order of the pipelines alternates): build a
    fresh iterator, skip `--warmup` batches (this includes filling the 10k-frame shuffle buffer),
    then time a fixed number of batches. The median over rounds is reported; ratio = mint/baseline
    (of frames/s). The process CPU time per frame (all threads, user + sys) is reported too: it is
    less sensitive than wall time to other processes sharing the cores (`host.loadavg_1m_*` tells
    whether there were any). Progress goes to stderr; stdout gets exactly one JSON line.

Run
    .venv/bin/python benchmarks/data_throughput.py            # ~2-3 min on 2 CPU cores
    .venv/bin/python benchmarks/data_throughput.py --quick    # fewer batches / rounds (smoke test)
    .venv/bin/python benchmarks/data_throughput.py --batch-size 128 --repeats 5

    Fixtures: $MINT_FIXTURES/rlds/... (default ../shared/fixtures next to the repository), or
    --bridge / --libero paths.
"""

from __future__ import annotations

import argparse
import gc
import glob
import json
import os
import pathlib
import platform
import resource
import statistics
import sys
import time

import numpy as np

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

# mint_jax.data._tf hides GPUs from TF and silences its C++ logging; import it before any TF op.
from mint_jax.data._tf import tf  # noqa: E402
from mint_jax.data.config import DataConfig, DatasetSpec  # noqa: E402
from mint_jax.data.dataset import open_dataset  # noqa: E402
from mint_jax.data.pipeline import Loader  # noqa: E402
from mint_jax.data.stats import compute_norm_stats  # noqa: E402

HORIZON = 16
IMAGE_SIZE = (224, 224)
CAMERAS = ("primary", "wrist")
SHUFFLE_BUFFER = 10_000  # DataConfig's default; the baseline uses the same
EPS = 1e-6


def log(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- hand-written baseline

# Per dataset: the train-shard glob, the action/state sizes and the camera -> flattened key map.
BASELINE_LAYOUTS = {
    "bridge": dict(
        shards="*-train.tfrecord-*",
        state_dim=7,
        cameras={"primary": "steps/observation/image_0", "wrist": "steps/observation/image_3"},
        gripper="bridge",
    ),
    "libero": dict(
        shards="*-train.tfrecord-*",
        state_dim=8,
        cameras={"primary": "steps/observation/image", "wrist": "steps/observation/wrist_image"},
        gripper="libero",
    ),
}


def _version_dir(path: str) -> pathlib.Path:
    p = pathlib.Path(path)
    if (p / "dataset_info.json").is_file():
        return p
    return sorted(d for d in p.iterdir() if (d / "dataset_info.json").is_file())[-1]


def _binarize_next_definite(g):
    """>0.95 -> 1, <0.05 -> 0, in-between -> the next definite value (the last definite one at
    the very end; a 0.5 threshold if nothing is definite)."""
    definite = (g > 0.95) | (g < 0.05)
    hard = tf.where(g > 0.5, 1.0, 0.0)
    d_idx = tf.reshape(tf.where(definite), [-1])  # int64 positions of definite values
    n_def = tf.size(d_idx, out_type=tf.int64)
    # number of definite values at or after t, counted from the end
    at_or_after = tf.cumsum(tf.cast(definite, tf.int64), reverse=True)
    k = tf.clip_by_value(n_def - at_or_after, 0, tf.maximum(n_def - 1, 0))
    return tf.cond(n_def > 0, lambda: tf.where(definite, hard, tf.gather(hard, tf.gather(d_idx, k))), lambda: hard)


def make_baseline(
    name: str,
    path: str,
    stats,
    *,
    decoded: bool,
    batch_size: int,
    shuffle: bool = True,
    repeat: bool = True,
    ids: bool = True,
) -> tf.data.Dataset:
    """`ids=False` is the minimal variant: no dataset / episode_id / step / episode_length fields."""
    lay = BASELINE_LAYOUTS[name]
    version_dir = _version_dir(path)
    files = sorted(glob.glob(str(version_dir / lay["shards"])))
    builder_name = json.loads((version_dir / "dataset_info.json").read_text())["name"]
    sd = lay["state_dim"]

    spec = {
        "steps/action": tf.io.FixedLenSequenceFeature([], tf.float32, allow_missing=True),
        "steps/observation/state": tf.io.FixedLenSequenceFeature([], tf.float32, allow_missing=True),
        "steps/language_instruction": tf.io.FixedLenSequenceFeature([], tf.string, allow_missing=True),
    }
    if decoded:
        for key in lay["cameras"].values():
            spec[key] = tf.io.FixedLenSequenceFeature([], tf.string, allow_missing=True)

    a_lo = stats.actions.q01.astype(np.float32)
    a_scale = (stats.actions.q99 - stats.actions.q01 + EPS).astype(np.float32)
    s_lo = stats.state.q01.astype(np.float32)
    s_scale = (stats.state.q99 - stats.state.q01 + EPS).astype(np.float32)
    motion = np.arange(7) < 6  # dims 0..5 are normalised / zero-padded; dim 6 (gripper) is not

    def to_frames(fname, index, record):
        ex = tf.io.parse_single_example(record, spec)
        act = tf.reshape(ex["steps/action"], [-1, 7])
        state = tf.reshape(ex["steps/observation/state"], [-1, sd])
        lang = ex["steps/language_instruction"]
        imgs = {cam: ex[key] for cam, key in lay["cameras"].items()} if decoded else {}
        if lay["gripper"] == "bridge":
            g = _binarize_next_definite(tf.clip_by_value(act[:, 6], 0.0, 1.0))
            act = tf.concat([act[:, :6], g[:, None]], 1)
            t = tf.maximum(tf.shape(act)[0] - 1, 0)  # drop the all-zero null last step
            act, state, lang = act[:t], state[:t], lang[:t]
            imgs = {c: v[:t] for c, v in imgs.items()}
        else:
            g = tf.clip_by_value((1.0 - act[:, 6]) / 2.0, 0.0, 1.0)
            act = tf.concat([act[:, :6], g[:, None]], 1)
            t = tf.shape(act)[0]
        # chunks[t, i] = a[t+i]; past the end: motion 0, gripper held at its last value
        idx = tf.range(t)[:, None] + tf.range(HORIZON)[None, :]
        pad = idx >= t
        chunks = tf.gather(act, tf.minimum(idx, t - 1))
        chunks = tf.where(pad[:, :, None] & motion, 0.0, chunks)
        norm = tf.clip_by_value((chunks - a_lo) / a_scale * 2.0 - 1.0, -1.0, 1.0)
        chunks = tf.where(motion, norm, chunks)
        state = tf.clip_by_value((state - s_lo) / s_scale * 2.0 - 1.0, -1.0, 1.0)
        out = {"state": state, "actions": chunks, "action_is_pad": pad, "language": lang}
        if ids:
            out["dataset"] = tf.fill([t], builder_name)
            out["episode_id"] = tf.fill([t], tf.strings.join([fname, "__", tf.strings.as_string(index)]))
            out["step"] = tf.range(t, dtype=tf.int32)
            out["episode_length"] = tf.fill([t], t)
        if decoded:
            out["images"] = imgs
        return out

    def decode(frame):
        images, masks = {}, {}
        for cam, jpeg in frame["images"].items():
            img = tf.io.decode_jpeg(jpeg, channels=3)
            img = tf.image.resize(img, IMAGE_SIZE, method="bilinear", antialias=True)
            img = tf.cast(tf.clip_by_value(tf.round(img), 0.0, 255.0), tf.uint8)
            images[cam] = tf.ensure_shape(img, [*IMAGE_SIZE, 3])
            masks[cam] = tf.reduce_max(img) > 0
        return {**frame, "images": images, "image_masks": masks}

    def read(path, fname):  # records with their file name and index in the file
        return tf.data.TFRecordDataset(path).scan(tf.constant(0, tf.int64), lambda i, r: (i + 1, (fname, i, r)))

    names = [pathlib.Path(f).name for f in files]
    ds = tf.data.Dataset.from_tensor_slices((files, names))
    if shuffle:
        ds = ds.shuffle(len(files), reshuffle_each_iteration=True)
    if repeat:
        ds = ds.repeat()
    ds = ds.interleave(read, cycle_length=len(files), block_length=1, num_parallel_calls=tf.data.AUTOTUNE)
    ds = ds.map(to_frames, num_parallel_calls=tf.data.AUTOTUNE).unbatch()
    if shuffle:
        ds = ds.shuffle(SHUFFLE_BUFFER)
    if decoded:
        ds = ds.map(decode, num_parallel_calls=tf.data.AUTOTUNE)
    ds = ds.batch(batch_size, drop_remainder=repeat)
    return ds.prefetch(tf.data.AUTOTUNE)


# ----------------------------------------------------------------------------- mint


def mint_config(path: str, *, decoded: bool, batch_size: int, shuffle: bool = True, repeat: bool = True) -> DataConfig:
    return DataConfig(
        datasets=(DatasetSpec(path=path),),
        horizon=HORIZON,
        batch_size=batch_size,
        normalization="quantile",
        short_episodes="pad",
        actions_only=not decoded,
        cameras=CAMERAS,
        image_size=IMAGE_SIZE,
        shuffle=shuffle,
        repeat=repeat,
        shuffle_buffer=SHUFFLE_BUFFER,
    )


# ----------------------------------------------------------------------------- checks + timing


def check_same_frames(name, path, stats, decoded) -> bool:
    """Unshuffled, one pass: the baseline's frames equal mint's (state, actions, pad, language, images)."""
    loader = Loader(
        mint_config(path, decoded=decoded, batch_size=64, shuffle=False, repeat=False),
        process_index=0,
        process_count=1,
        norm_stats=[stats],
    )
    base = make_baseline(name, path, stats, decoded=decoded, batch_size=64, shuffle=False, repeat=False)
    m, b = list(loader), list(base.as_numpy_iterator())
    cat = lambda bs, f: np.concatenate([f(x) for x in bs])  # noqa: E731
    fields = [
        lambda x, k=k: x[k]
        for k in ("state", "actions", "action_is_pad", "language", "dataset", "episode_id", "step", "episode_length")
    ]
    if decoded:
        fields += [lambda x, c=c: x["images"][c] for c in CAMERAS]
        fields += [lambda x, c=c: x["image_masks"][c] for c in CAMERAS]
    ok = True
    for f in fields:
        xm, xb = cat(m, f), cat(b, f)
        if xm.shape != xb.shape:
            ok = False
        elif xm.dtype.kind == "f":
            ok &= bool(np.allclose(xm, xb, atol=1e-5))
        elif xm.dtype == np.uint8:  # resize rounding may differ by one grey level at most
            ok &= int(np.abs(xm.astype(np.int16) - xb).max()) <= 1
        else:
            ok &= bool(np.array_equal(xm, xb))
    return ok


def _cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF)  # all threads of this process (tf.data's included)
    return ru.ru_utime + ru.ru_stime


def time_run(make_iter, warmup: int, n: int) -> tuple[float, float, float]:
    """(frames/s, process CPU microseconds per frame) over n timed batches of a fresh iterator, and
    the seconds its warm-up took. CPU time per frame is less sensitive than wall time to other
    processes competing for the cores."""
    t0 = time.perf_counter()
    it = make_iter()
    for _ in range(warmup):
        batch = next(it)
    t1, c1 = time.perf_counter(), _cpu_s()
    frames = 0
    for _ in range(n):
        batch = next(it)
        frames += len(batch["actions"])
    t2, c2 = time.perf_counter(), _cpu_s()
    del it, batch
    gc.collect()
    return frames / (t2 - t1), 1e6 * (c2 - c1) / frames, t1 - t0


def host_info() -> dict:
    cpu_model = ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "cpu_model": cpu_model,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "loadavg_1m_start": round(os.getloadavg()[0], 2),
    }


def main(argv=None) -> int:
    fixtures = pathlib.Path(os.environ.get("MINT_FIXTURES", REPO_ROOT.parent / "shared" / "fixtures"))
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--bridge", default=str(fixtures / "rlds" / "bridge_dataset"))
    p.add_argument("--libero", default=str(fixtures / "rlds" / "libero_10_no_noops"))
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--quick", action="store_true", help="fewer batches and rounds (smoke test)")
    p.add_argument("--repeats", type=int, default=None, help="timed rounds per pipeline (default 3; 1 with --quick)")
    p.add_argument("--warmup", type=int, default=5, help="untimed batches after building the iterator")
    p.add_argument(
        "--frames-actions",
        type=int,
        default=None,
        help="frames timed per round, actions-only (default 160000; 9600 with --quick)",
    )
    p.add_argument(
        "--frames-decoded",
        type=int,
        default=None,
        help="frames timed per round, decoded (default 1600; 640 with --quick)",
    )
    p.add_argument("--no-check", action="store_true", help="skip the baseline-equals-mint output check")
    args = p.parse_args(argv)

    repeats = args.repeats or (1 if args.quick else 3)
    frames_actions = args.frames_actions or (9_600 if args.quick else 160_000)
    frames_decoded = args.frames_decoded or (640 if args.quick else 1_600)
    bs = args.batch_size
    n_batches = {"actions_only": max(1, frames_actions // bs), "decoded_224": max(1, frames_decoded // bs)}

    t_start = time.perf_counter()
    host = host_info()  # before any work: the load average then is other processes' load
    datasets = {"bridge": args.bridge, "libero": args.libero}
    stats = {}
    for name, path in datasets.items():
        t0 = time.perf_counter()
        stats[name] = compute_norm_stats([open_dataset(path)], progress=False)
        log(f"[stats] {name}: {stats[name].metadata['num_frames']} frames ({time.perf_counter() - t0:.1f}s)")

    cases, check = [], {}
    for name, path in datasets.items():
        for mode in ("actions_only", "decoded_224"):
            decoded = mode == "decoded_224"
            key = f"{name}/{mode}"
            if not args.no_check:
                check[key] = check_same_frames(name, path, stats[name], decoded)
                log(f"[check] {key}: outputs match = {check[key]}")
            loader = Loader(
                mint_config(path, decoded=decoded, batch_size=bs),
                process_index=0,
                process_count=1,
                norm_stats=[stats[name]],
            )
            base = make_baseline(name, path, stats[name], decoded=decoded, batch_size=bs)
            minimal = make_baseline(name, path, stats[name], decoded=decoded, batch_size=bs, ids=False)
            makers = {
                "mint": lambda loader=loader: iter(loader),
                "baseline": lambda base=base: base.as_numpy_iterator(),
                "baseline_minimal": lambda minimal=minimal: minimal.as_numpy_iterator(),
            }
            runs, warm, cpu = ({k: [] for k in makers} for _ in range(3))
            for r in range(repeats):
                order = list(makers) if r % 2 == 0 else list(makers)[::-1]
                for which in order:
                    fps, cpu_us, w = time_run(makers[which], args.warmup, n_batches[mode])
                    runs[which].append(fps)
                    cpu[which].append(cpu_us)
                    warm[which].append(w)
                    log(
                        f"[{key}] round {r + 1}/{repeats} {which:16s} {fps:10.1f} frames/s "
                        f"{cpu_us:8.1f} cpu-us/frame (warm-up {w:.2f}s, {n_batches[mode]} batches)"
                    )
            med = {k: statistics.median(v) for k, v in runs.items()}
            m, b = med["mint"], med["baseline"]
            case = {
                "dataset": name,
                "mode": mode,
                "ratio": round(m / b, 3),
                "ratio_vs_minimal": round(m / med["baseline_minimal"], 3),
                "timed_batches": n_batches[mode],
            }
            for k in makers:
                case[f"{k}_fps"] = round(med[k], 1)
                case[f"{k}_runs"] = [round(x, 1) for x in runs[k]]
                case[f"{k}_cpu_us_per_frame"] = round(statistics.median(cpu[k]), 1)
            case["warmup_s"] = {k: round(statistics.median(v), 2) for k, v in warm.items()}
            cases.append(case)
            log(
                f"[{key}] mint {m:.1f} / baseline {b:.1f} frames/s -> ratio {m / b:.3f} "
                f"(vs minimal baseline {m / med['baseline_minimal']:.3f})"
            )
            del loader, base, minimal, makers
            gc.collect()

    result = {
        "benchmark": "data_throughput",
        "host": {**host, "loadavg_1m_end": round(os.getloadavg()[0], 2)},
        "tf_version": tf.__version__,
        "numpy_version": np.__version__,
        "batch_size": bs,
        "horizon": HORIZON,
        "image_size": list(IMAGE_SIZE),
        "cameras": list(CAMERAS),
        "shuffle_buffer": SHUFFLE_BUFFER,
        "repeats": repeats,
        "warmup_batches": args.warmup,
        "quick": args.quick,
        "datasets": datasets,
        "outputs_match": check or None,
        "cases": cases,
        "min_ratio": round(min(c["ratio"] for c in cases), 3),
        "min_ratio_vs_minimal": round(min(c["ratio_vs_minimal"] for c in cases), 3),
        "total_s": round(time.perf_counter() - t_start, 1),
    }
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
