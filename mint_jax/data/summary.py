"""`mint data inspect`: what a dataset holds (schema, sizes, instructions) and a picture of it."""

from __future__ import annotations

import dataclasses

import numpy as np

from mint_jax.data import rlds
from mint_jax.data._tf import tf, tfds
from mint_jax.data.dataset import OpenedDataset, canonical_episodes, iterate_numpy
from mint_jax.data.episode_filter import FILE_PATH, check_patterns, keep_np
from mint_jax.files import figure, save_figure


def feature_table(features, prefix: str = "") -> dict:
    """Flatten a TFDS feature tree: {'steps/observation/image_0': {shape, dtype, kind}, ...}."""
    out = {}
    if isinstance(features, tfds.features.FeaturesDict):
        for k, v in features.items():
            out.update(feature_table(v, f"{prefix}{k}/"))
    elif isinstance(features, tfds.features.Dataset):
        out.update(feature_table(features.feature, prefix))
    else:
        dtype = np.dtype(features.np_dtype)
        entry = {
            "shape": list(features.shape),
            "dtype": "string" if dtype.kind == "O" else dtype.name,
            "kind": type(features).__name__,
        }
        if isinstance(features, tfds.features.Image):
            entry["encoding"] = getattr(features, "_encoding_format", None) or "png"
        out[prefix.rstrip("/")] = entry
    return out


def list_episodes(ds: OpenedDataset, pattern: str | None = None) -> list[dict]:
    """Every episode's id, length, file path and first instruction, in reading order; `pattern`: only those whose
    filter key (`data/episode_filter.py`: file path, instruction, id, one per line) matches it, as `include` does.
    An id picks one episode with `DatasetSpec(include=("^ID$",))`."""
    spec = dataclasses.replace(ds.spec, include=check_patterns(pattern, "include") if pattern else (), exclude=())
    lay = ds.layout
    keys = [lay.action_key] + ([lay.language_key] if lay.language_key else [])
    out = []
    for ep in iterate_numpy(rlds.read_episodes(ds.source, keys, (FILE_PATH,)), ds.source.files, ds.source.directory):
        eid, path = ep["episode_id"].decode(), ep["metadata"][FILE_PATH].decode()
        steps = ep["steps"]
        text = steps[lay.language_key][0].decode() if lay.language_key and len(steps[lay.action_key]) else ""
        if keep_np(spec, path, text, eid):
            n = int(len(steps[lay.action_key]))
            out.append({"episode_id": eid, "steps": n, "file_path": path, "language": text})
    return out


def summarize(ds: OpenedDataset, *, max_instructions: int = 5, progress: bool = True) -> dict:
    """Counts every episode and step (one pass over actions and language only)."""
    from tqdm.auto import tqdm

    src, lay = ds.source, ds.layout
    keys = [lay.action_key] + ([lay.language_key] if lay.language_key else [])
    lengths, instructions = [], {}
    raw = rlds.read_episodes(src, keys)
    with tqdm(total=src.num_episodes, desc="inspect", unit="ep", disable=not progress) as bar:
        for ep in iterate_numpy(raw, src.files, src.directory):
            lengths.append(len(ep["steps"][lay.action_key]))
            if lay.language_key and lengths[-1]:
                text = ep["steps"][lay.language_key][0].decode()
                instructions[text] = instructions.get(text, 0) + 1
            bar.update(1)
    lengths = np.asarray(lengths)
    return {
        "dataset": src.name,
        "path": str(src.directory),
        "split": src.split,
        "layout": lay.name,
        "num_episodes": int(len(lengths)),
        "num_steps": int(lengths.sum()),
        "num_frames": int(lengths.sum() - (len(lengths) if lay.drop_last_step else 0)),
        "episode_length": {"min": int(lengths.min()), "mean": float(lengths.mean()), "max": int(lengths.max())},
        "num_files": len(src.files),
        "cameras": dict(lay.cameras),
        "state_dim": ds.state_dim,
        "num_instructions": len(instructions),
        "sample_instructions": sorted(instructions, key=lambda s: -instructions[s])[:max_instructions],
        "features": feature_table(src.features),
    }


def plot_dataset(ds: OpenedDataset, out_path, *, num_episodes: int = 3, frames_per_camera: int = 4) -> str:
    """PNG: sample frames of the first episode per camera, and canonical actions of a few episodes."""
    eps = list(
        iterate_numpy(canonical_episodes(ds, with_images=True).take(num_episodes), ds.source.files, ds.source.directory)
    )
    cams = list(ds.layout.cameras)
    rows = len(cams) + 1
    fig = figure(3 * frames_per_camera, 2.6 * rows, constrained_layout=True)
    grid = fig.add_gridspec(rows, frames_per_camera)
    first = eps[0]
    t = len(first["actions"])
    picks = np.linspace(0, max(t - 1, 0), frames_per_camera).astype(int)
    for r, cam in enumerate(cams):
        for c, step in enumerate(picks):
            ax = fig.add_subplot(grid[r, c])
            jpeg = first["images"][cam][step]
            img = tf.io.decode_jpeg(jpeg, channels=3).numpy() if len(jpeg) else np.zeros((8, 8, 3), np.uint8)
            ax.imshow(img)
            dummy = " (all-zero dummy)" if img.max() == 0 else ""
            ax.set_title(f"{cam} t={step}{dummy}", fontsize=8)
            ax.axis("off")
    ax = fig.add_subplot(grid[rows - 1, :])
    grip = ax.twinx()  # the gripper lives in [0, 1]; motion deltas are orders of magnitude smaller
    names = ["dx", "dy", "dz", "dr1", "dr2", "dr3"]
    for i, ep in enumerate(eps):
        alpha = 1.0 - 0.3 * i
        for d in range(6):
            ax.plot(ep["actions"][:, d], color=f"C{d}", alpha=alpha, label=names[d] if i == 0 else None)
        grip.plot(
            ep["actions"][:, 6], color="k", linestyle="--", alpha=alpha, label="gripper (1=open)" if i == 0 else None
        )
    ax.set_xlabel("step")
    ax.set_ylabel("motion deltas")
    grip.set_ylabel("gripper")
    grip.set_ylim(-0.05, 1.05)
    ax.set_title(
        f"{ds.name}: canonical actions of {len(eps)} episode(s); instruction: {first['language'][0].decode()[:60]!r}",
        fontsize=9,
    )
    handles = ax.get_legend_handles_labels()
    ghandles = grip.get_legend_handles_labels()
    ax.legend(handles[0] + ghandles[0], handles[1] + ghandles[1], ncol=7, fontsize=7, loc="upper right")
    save_figure(fig, out_path, dpi=80)
    return str(out_path)
