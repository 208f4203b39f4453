"""Frames of the tabletop scene for videos and GIFs, drawn by MuJoCo C on the CPU (no JAX, no MJX).

    frames = render_frames(qpos_TQ, mocap_pos=mocap_TM3, camera="front", size=(128, 128))  # uint8 (T, H, W, 3)
    write_gif("ep.gif", [frames_ep0, frames_ep1], fps=10)                                  # episodes side by side
    backend()                                                                              # which path drew them

Why: an evaluation rollout in MJX yields qpos trajectories; turning them into pictures needs no
accelerator, so each frame's state is copied into a `mujoco.MjData` of `scene.build_model()`,
`mj_forward` places the bodies, and `mujoco.Renderer` (OpenGL) draws it.

Two drawing paths (`backend()` says which one `render_frames` used last, or would use):
    'mujoco:<MUJOCO_GL>'  `mujoco.Renderer`, shadows and reflections off: with MuJoCo's default flags
                          a 64x64 or 128x128 frame took ~370 ms on llvmpipe here, without them ~25 ms
                          (a bare update_scene + render loop; ~32-35 ms per frame through
                          `render_frames`, with mj_forward, on the loaded 2-core CPU).
    'schematic'           a top-down matplotlib sketch from body positions (cubes as squares, the
                          target disc as a circle, the gripper's 'grip' site as a cross, the arm as a
                          line through its bodies' origins), used when no OpenGL context can be made,
                          so GIFs always work. `camera` is ignored there.

OpenGL backend choice: MuJoCo picks its GL backend from the environment variable MUJOCO_GL when
`mujoco` is first imported. Importing this module sets MUJOCO_GL=egl if the user has not set it
(EGL works headless, here on Mesa's llvmpipe). That only takes effect if this module is imported
before anything else imports `mujoco` (`mint_jax.sim.scene` does): import it first, or export
MUJOCO_GL yourself (egl, osmesa, glfw). Otherwise MuJoCo's default (glfw) usually fails on a headless
machine, and `render_frames` falls back to the schematic with a warning saying why.
"""

from __future__ import annotations

import os
import sys
import warnings

if "MUJOCO_GL" not in os.environ and "mujoco" not in sys.modules:
    os.environ["MUJOCO_GL"] = "egl"  # before `import mujoco`: its GL backend is chosen at import

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mint_jax.sim import scene  # noqa: E402

_renderers: dict = {}  # (id(model), H, W) -> mujoco.Renderer, reused across calls
_backend: str | None = None  # the path of the last render_frames call (or of the probe)
_gl_error: str | None = None  # why the OpenGL path failed, once it has


def _gl_name() -> str:
    """The GL backend mujoco chose when it was imported (read from mujoco, not the environment)."""
    try:
        from mujoco.rendering.classic import gl_context

        gl = gl_context._MUJOCO_GL  # noqa: SLF001
    except (ImportError, AttributeError):
        gl = os.environ.get("MUJOCO_GL", "")
    return f"mujoco:{gl or 'default'}"


def _gl_renderer(model: mujoco.MjModel, h: int, w: int) -> mujoco.Renderer:
    key = (id(model), h, w)
    if key not in _renderers:
        r = mujoco.Renderer(model, h, w)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        _renderers[key] = r
    return _renderers[key]


def backend() -> str:
    """'mujoco:<MUJOCO_GL>' or 'schematic': the path the last `render_frames` call took; before any
    call, the path `render_frames(backend='auto')` would take (probes a tiny OpenGL context once)."""
    global _backend, _gl_error
    if _backend is None:
        try:
            _gl_renderer(scene.build_model(), 8, 8)
            _backend = _gl_name()
        except Exception as e:  # noqa: BLE001 - any GL failure means: use the schematic
            _gl_error, _backend = f"{type(e).__name__}: {e}", "schematic"
    return _backend


def _check(qpos_TQ, mocap_pos, nq: int, nmocap: int):
    q = np.asarray(qpos_TQ, np.float64)
    if q.ndim == 1:
        q = q[None]
    if q.ndim != 2 or q.shape[1] != nq:
        raise ValueError(f"qpos must be (T, {nq}) (or ({nq},)), got shape {np.shape(qpos_TQ)}")
    mp = None
    if mocap_pos is not None:
        mp = np.asarray(mocap_pos, np.float64)
        if mp.ndim == 2:
            mp = mp[None]
        if mp.shape != (q.shape[0], nmocap, 3):
            raise ValueError(
                f"mocap_pos must be (T, nmocap, 3) = ({q.shape[0]}, {nmocap}, 3) to match qpos "
                f"{q.shape}, got shape {np.shape(mocap_pos)}"
            )
    return q, mp


def render_frames(
    qpos_TQ,
    *,
    mocap_pos=None,
    camera: str | int = "front",
    size=(128, 128),
    model: mujoco.MjModel | None = None,
    backend: str = "auto",
) -> np.ndarray:
    """Draw each state of a trajectory: qpos (T, nq) [+ mocap_pos (T, nmocap, 3)] -> uint8 (T, H, W, 3).

    size is (height, width). model defaults to `scene.build_model()`. backend: 'auto' (OpenGL via
    `mujoco.Renderer`; the schematic if no GL context can be made), 'mujoco' (OpenGL or raise), or
    'schematic'. `backend()` (module function) reports the path taken. Without mocap_pos the mocap
    bodies stay where the model puts them.
    """
    global _backend, _gl_error
    m = model if model is not None else scene.build_model()
    h, w = (int(size[0]), int(size[1])) if np.ndim(size) == 1 and len(size) == 2 else (None, None)
    if h is None or h <= 0 or w <= 0:
        raise ValueError(f"size must be (height, width) with positive entries, got {size!r}")
    if backend not in ("auto", "mujoco", "schematic"):
        raise ValueError(f"backend must be 'auto', 'mujoco' or 'schematic', got {backend!r}")
    q, mp = _check(qpos_TQ, mocap_pos, m.nq, m.nmocap)
    d = mujoco.MjData(m)
    if backend != "schematic" and (w > m.vis.global_.offwidth or h > m.vis.global_.offheight):
        raise ValueError(
            f"size (height, width) = {(h, w)} exceeds the model's offscreen buffer "
            f"({m.vis.global_.offheight}, {m.vis.global_.offwidth}); raise model.vis.global_.offwidth/"
            "offheight"
        )

    renderer = None
    if backend == "auto" and _gl_error is not None:
        pass  # OpenGL already failed in this process (warned then): straight to the schematic
    elif backend != "schematic":
        try:
            renderer = _gl_renderer(m, h, w)
        except Exception as e:  # noqa: BLE001
            _gl_error = f"{type(e).__name__}: {e}"
            if backend == "mujoco":
                raise RuntimeError(
                    f"mujoco.Renderer unavailable ({_gl_error}); MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}"
                ) from e
            warnings.warn(
                f"no OpenGL context ({_gl_error}); drawing top-down schematics instead. Set "
                "MUJOCO_GL=egl (or osmesa) before mujoco is first imported.",
                stacklevel=2,
            )
    sketch = None if renderer is not None else _Schematic(m, h, w)

    frames = np.empty((q.shape[0], h, w, 3), np.uint8)
    for t in range(q.shape[0]):
        d.qpos[:] = q[t]
        if mp is not None:
            d.mocap_pos[:] = mp[t]
        mujoco.mj_forward(m, d)
        if renderer is not None:
            renderer.update_scene(d, camera)
            renderer.render(out=frames[t])
        else:
            frames[t] = sketch.draw(d)
    _backend = _gl_name() if renderer is not None else "schematic"
    return frames


class _Schematic:
    """Top-down matplotlib sketch of the tabletop from body positions, oriented like the 'front'
    camera: world +y to the right, world +x (away from the robot's base) down the image."""

    X_RANGE, Y_RANGE = (0.0, 0.9), (-0.45, 0.45)  # metres: the robot's base to past the cubes

    def __init__(self, m: mujoco.MjModel, h: int, w: int):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Polygon

        self.m, self.h, self.w = m, h, w
        self.fig = Figure(figsize=(w / 100, h / 100), dpi=100, facecolor=(0.5, 0.45, 0.4))
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes((0, 0, 1, 1))
        ax.set_xlim(*self.Y_RANGE)
        ax.set_ylim(self.X_RANGE[1], self.X_RANGE[0])  # small x (the robot) at the top
        ax.axis("off")
        self.boxes, self.discs = [], []
        for g in range(m.ngeom):  # free bodies' boxes (the cubes) and mocap bodies' geoms (the target)
            b = m.geom_bodyid[g]
            rgba = np.clip(m.geom_rgba[g], 0, 1)
            free = m.body_jntnum[b] > 0 and m.jnt_type[m.body_jntadr[b]] == mujoco.mjtJoint.mjJNT_FREE
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX and free:
                p = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, color=tuple(rgba[:3]), zorder=3))
                self.boxes.append((g, m.geom_size[g][:2].copy(), p))
            elif m.body_mocapid[b] >= 0:
                p = ax.add_patch(
                    Circle(
                        (0, 0), float(m.geom_rbound[g]), color=tuple(rgba[:3]), alpha=float(max(rgba[3], 0.4)), zorder=2
                    )
                )
                self.discs.append((g, p))
        # the arm: a polyline through the origins of bodies 'link*' and 'hand'
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) or "" for i in range(m.nbody)]
        self.arm_ids = [i for i, n in enumerate(names) if n.startswith("link") or n == "hand"]
        (self.arm,) = ax.plot([], [], "-o", color=(0.9, 0.9, 0.92), lw=max(1.0, w / 40), ms=max(1.0, w / 60), zorder=4)
        self.grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "grip")
        (self.cross,) = ax.plot([], [], "x", color=(1, 0, 1), ms=max(3.0, w / 12), mew=max(1.0, w / 64), zorder=5)

    def draw(self, d: mujoco.MjData) -> np.ndarray:
        signs = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], np.float64)
        for g, half, p in self.boxes:  # corners of the box's horizontal section, as (y, x)
            R = d.geom_xmat[g].reshape(3, 3)
            xy = d.geom_xpos[g][:2] + (signs * half) @ R[:2, :2].T
            p.set_xy(xy[:, ::-1])
        for g, p in self.discs:
            p.center = (d.geom_xpos[g][1], d.geom_xpos[g][0])
        if self.arm_ids:
            xy = d.xpos[self.arm_ids]
            self.arm.set_data(xy[:, 1], xy[:, 0])
        if self.grip >= 0:
            self.cross.set_data([d.site_xpos[self.grip][1]], [d.site_xpos[self.grip][0]])
        self.canvas.draw()
        img = np.asarray(self.canvas.buffer_rgba())[..., :3]
        if img.shape[:2] != (self.h, self.w):  # figure sizes round to whole pixels
            ys = np.linspace(0, img.shape[0] - 1, self.h).round().astype(int)
            xs = np.linspace(0, img.shape[1] - 1, self.w).round().astype(int)
            img = img[ys][:, xs]
        return np.ascontiguousarray(img, dtype=np.uint8)


def write_gif(path, frames, fps: float = 10) -> None:
    """Write uint8 frames (T, H, W, 3) — or a list of such arrays, tiled left to right — as a looping
    GIF. Episodes of different lengths are padded with their last frame; heights must agree."""
    from PIL import Image

    clips = [frames] if isinstance(frames, np.ndarray) else list(frames)
    if not clips:
        raise ValueError("write_gif got no frames")
    arrs = []
    for i, c in enumerate(clips):
        a = np.asarray(c)
        if a.ndim != 4 or a.shape[-1] != 3 or a.shape[0] == 0:
            raise ValueError(f"frames[{i}] must be (T>0, H, W, 3), got shape {a.shape}")
        if a.dtype != np.uint8:
            raise ValueError(f"frames[{i}] must be uint8, got {a.dtype} (shape {a.shape})")
        arrs.append(a)
    if len({a.shape[1] for a in arrs}) != 1:
        raise ValueError(f"episodes must share a height to be tiled, got shapes {[a.shape for a in arrs]}")
    T = max(a.shape[0] for a in arrs)
    padded = [np.concatenate([a, np.repeat(a[-1:], T - a.shape[0], 0)]) if a.shape[0] < T else a for a in arrs]
    tiled = np.concatenate(padded, axis=2)
    images = [Image.fromarray(f) for f in tiled]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0, optimize=False
    )
