"""Evaluation outputs: `results.json` (success per task with 95% Wilson intervals), a bar plot and a
rollout GIF."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (well-behaved at 0 and n, unlike the normal
    approximation)."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def public(results: dict) -> dict:
    """The JSON-able part of `evaluate`'s output (no frames)."""
    return {k: v for k, v in results.items() if not k.startswith("_")}


def plot_success(results: dict, path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["tasks"])
    rate = np.array([results["tasks"][n]["success_rate"] for n in names])
    ci = np.array([results["tasks"][n]["ci95"] for n in names])
    err = np.stack([rate - ci[:, 0], ci[:, 1] - rate])
    fig, ax = plt.subplots(figsize=(1.4 * len(names) + 2, 3.2))
    ax.bar(names, 100 * rate, color="tab:blue", yerr=100 * err, capsize=4)
    for i, n in enumerate(names):
        t = results["tasks"][n]
        ax.text(i, 2, f"{t['successes']}/{t['episodes']}", ha="center", color="white", fontsize=8)
    ax.axhline(100 * results["average_success"], color="k", ls="--", lw=1,
               label=f"average {100 * results['average_success']:.0f}%")
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%) with 95% CI")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title("MJX evaluation")
    fig.tight_layout()
    path = pathlib.Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_gif(results: dict, env, path, size=(128, 128), fps: int = 10):
    """A GIF of the recorded first episodes (side by side); returns (path, render backend)."""
    from mint_jax.sim import render

    frames, target, lens = results["_frames"], results["_target"], results["_frame_lengths"]
    clips = []
    for i in range(len(frames)):
        n = int(lens[i]) if lens[i] > 0 else frames.shape[1]
        q = frames[i, :max(n, 1)]
        mocap = np.repeat(np.asarray(target[i])[None, None], len(q), axis=0)
        clips.append(render.render_frames(q, mocap_pos=mocap, camera="front", size=size))
    render.write_gif(path, clips, fps=fps)
    return pathlib.Path(path), render.backend()


def write_all(results: dict, env, out) -> dict:
    """results.json, success.png and rollouts.gif under `out`; returns their paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"results": out / "results.json", "plot": plot_success(results, out / "success.png")}
    paths["results"].write_text(json.dumps(public(results), indent=2))
    try:
        gif, backend = write_gif(results, env, out / "rollouts.gif")
        paths["gif"], paths["gif_backend"] = gif, backend
    except Exception as e:  # a GIF is a nicety: never lose the results for it
        paths["gif_error"] = f"{type(e).__name__}: {e}"
    return paths
