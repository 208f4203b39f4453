"""Evaluation outputs: `results.json` (success per task with 95% Wilson intervals), a bar plot and a
rollout GIF."""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

from mint_jax.files import figure, save_figure
from mint_jax.sim import render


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


def beats(a_ci95, b_ci95) -> str:
    """Whether A beats B, from their 95% intervals: 'holds' when A's lies above B's, 'does not hold' when B's lies above
    A's, else 'not distinguishable at this sample size' (the ablation studies' verdicts)."""
    (alo, ahi), (blo, bhi) = a_ci95, b_ci95
    return "holds" if alo > bhi else "does not hold" if ahi < blo else "not distinguishable at this sample size"


def public(results: dict) -> dict:
    """The JSON-able part of `evaluate`'s output (no frames)."""
    return {k: v for k, v in results.items() if not k.startswith("_")}


def plot_success(results: dict, path, title: str = "MJX evaluation", *, labels=None) -> pathlib.Path:
    """Success per task (`results["tasks"]`) with 95% CIs and the average line; `labels`: the bars' names
    (default: the task names). More than 12 tasks (LIBERO-90) get narrow bars without counts."""
    names = list(results["tasks"])
    labels = names if labels is None else [str(x) for x in labels]
    rate = np.array([results["tasks"][n]["success_rate"] for n in names])
    ci = np.array([results["tasks"][n]["ci95"] for n in names])
    err = np.stack([rate - ci[:, 0], ci[:, 1] - rate])
    many = len(names) > 12
    fig = figure(0.3 * len(names) + 3 if many else 1.4 * len(names) + 2, 3.2)
    ax = fig.subplots()
    ax.bar(labels, 100 * rate, color="tab:blue", yerr=100 * err, capsize=2 if many else 4)
    if many:
        ax.tick_params(axis="x", labelsize=6, rotation=90)
    for i, n in enumerate(names if not many else ()):
        t = results["tasks"][n]
        ax.text(i, 2, f"{t['successes']}/{t['episodes']}", ha="center", color="white", fontsize=8)
    ax.axhline(
        100 * results["average_success"],
        color="k",
        ls="--",
        lw=1,
        label=f"average {100 * results['average_success']:.0f}%",
    )
    ax.set_ylim(0, 105)
    ax.set_ylabel("success (%) with 95% CI")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


_GIF_WORKER = """
import sys, numpy as np
from mint_jax.sim import render
z = np.load(sys.argv[1])
clips = [render.render_frames(z[f"q{i}"], mocap_pos=z[f"m{i}"], camera="front", size=(int(z["h"]), int(z["w"])))
         for i in range(int(z["n"]))]
render.write_gif(sys.argv[2], clips, fps=int(z["fps"]))
print(render.backend())
"""


def write_gif(results: dict, env, path, size=(128, 128), fps: int = 10):
    """A GIF of the recorded first episodes (side by side); returns (path, render backend).

    Frames are rendered in a fresh subprocess with MUJOCO_GL=egl (MuJoCo picks its GL backend at
    import, and EGL rendering crashed inside a process that had run the XLA:CPU evaluation); if that
    fails, here with whatever GL this process has, else as top-down schematics (`sim/render.py`)."""

    frames, target, lens = results["_frames"], results["_target"], results["_frame_lengths"]
    arrays = {"n": len(frames), "h": size[0], "w": size[1], "fps": fps}
    for i in range(len(frames)):
        n = int(lens[i]) if lens[i] > 0 else frames.shape[1]
        q = np.asarray(frames[i, : max(n, 1)])
        arrays[f"q{i}"] = q
        arrays[f"m{i}"] = np.repeat(np.asarray(target[i])[None, None], len(q), axis=0)
    path = pathlib.Path(path)
    with tempfile.TemporaryDirectory() as tmp:
        npz = os.path.join(tmp, "frames.npz")
        np.savez(npz, **arrays)
        env_vars = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        r = subprocess.run(
            [sys.executable, "-c", _GIF_WORKER, npz, str(path)],
            env=env_vars,
            capture_output=True,
            text=True,
            timeout=600,
        )
        if r.returncode == 0 and path.exists():
            return path, r.stdout.strip().splitlines()[-1]

    clips = [
        render.render_frames(arrays[f"q{i}"], mocap_pos=arrays[f"m{i}"], camera="front", size=size)
        for i in range(arrays["n"])
    ]
    render.write_gif(path, clips, fps=fps)
    return path, render.backend()


def write_all(results: dict, env, out) -> dict:
    """success.png, rollouts.gif, then results.json (last: it marks a finished evaluation) under
    `out`; returns their paths."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"results": out / "results.json", "plot": plot_success(results, out / "success.png")}
    pub = public(results)
    try:
        gif, backend = write_gif(results, env, out / "rollouts.gif")
        paths["gif"], paths["gif_backend"] = gif, backend
        pub["gif_renderer"] = backend
    except Exception as e:  # a GIF is a nicety: never lose the results for it
        paths["gif_error"] = pub["gif_error"] = f"{type(e).__name__}: {e}"
    paths["results"].write_text(json.dumps(pub, indent=2))
    return paths
