"""Frames and cameras (`mint_jax.sim.render`, `mint_jax.sim.raycam`): render_frames shapes and that a
frame changes when a cube moves (OpenGL path and schematic fallback), write_gif writes a readable
tiled multi-frame GIF, and the MJX RayCamera (jit + vmap over a batch of 2 at 16x16) agrees with
MuJoCo C's `mj_ray`.

OpenGL is expected where its library is installed (libEGL for MUJOCO_GL=egl, render.py's default;
libOSMesa for osmesa): there a frame drawn by the schematic fallback fails the test, so a broken GL
renderer cannot pass for a working one. Where the library is missing (OSMesa on the CI machine) the
fallback is what must happen, and it is checked; `MINT_REQUIRE_GL=1` / `=0` overrides the guess. The
fallback itself is also tested in this process with a GL failure forced.

The OpenGL and MJX checks run in subprocesses: MuJoCo picks its GL backend (MUJOCO_GL) when first
imported, and MJX on the CPU needs XLA_FLAGS set before jax is imported (SIM-NOTES), neither of
which this pytest process can promise."""

import ctypes.util
import json
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from PIL import Image

from mint_jax.sim import render, scene
from tests.fixtures import REPO_ROOT, xla_flags


def _run(code: str, env_extra: dict, drop=(), timeout=240) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in drop} | env_extra
    r = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert r.returncode == 0, r.stderr[-3000:]
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def _moving_cube_qpos():
    m = scene.build_model()
    q = np.tile(scene.home_qpos(m), (2, 1))
    adr = m.jnt_qposadr[m.body_jntadr[m.body("cube_a").id]]
    q[1, adr : adr + 2] += [0.08, -0.15]
    return m, q


def test_render_frames_schematic_shape_and_motion():
    m, q = _moving_cube_qpos()
    mocap = np.zeros((2, m.nmocap, 3)) + [0.6, -0.2, 0.001]
    f = render.render_frames(q, mocap_pos=mocap, size=(48, 64), backend="schematic")
    assert f.shape == (2, 48, 64, 3) and f.dtype == np.uint8
    assert render.backend() == "schematic"
    assert np.abs(f[0].astype(int) - f[1].astype(int)).sum() > 0
    with pytest.raises(ValueError, match=r"\(T, 23\).*\(2, 5\)"):
        render.render_frames(np.zeros((2, 5)), backend="schematic")
    with pytest.raises(ValueError, match=r"mocap_pos.*\(3, 3\)"):
        render.render_frames(q, mocap_pos=np.zeros((3, 3)), backend="schematic")


_GL_CODE = """
import json, os, warnings, numpy as np
from mint_jax.sim import render, scene
m = scene.build_model()
q = np.tile(scene.home_qpos(m), (2, 1))
adr = m.jnt_qposadr[m.body_jntadr[m.body('cube_a').id]]
q[1, adr:adr + 2] += [0.08, -0.15]
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter('always')
    f = render.render_frames(q, camera='front', size=(32, 40))
used = render.backend()
s = render.render_frames(q, size=(32, 40), backend='schematic')
print('RESULT ' + json.dumps({'shape': list(f.shape), 'dtype': str(f.dtype), 'backend': used,
      'mujoco_gl': os.environ.get('MUJOCO_GL'), 'diff': int(np.abs(f[0].astype(int) - f[1].astype(int)).sum()),
      'vs_schematic': float(np.abs(f.astype(int) - s.astype(int)).mean()), 'std': float(f.std()),
      'warnings': [str(w.message) for w in caught]}))
"""

GL_LIBRARY = {"egl": "EGL", "osmesa": "OSMesa"}


def _gl_expected(gl: str) -> bool:
    """Whether MUJOCO_GL=`gl` must render with OpenGL here: its library is installed (MINT_REQUIRE_GL=1 / 0
    overrides). A probe that made a context itself would fail exactly when MuJoCo's does and excuse it."""
    forced = os.environ.get("MINT_REQUIRE_GL")
    if forced in ("0", "1"):
        return forced == "1"
    return ctypes.util.find_library(GL_LIBRARY[gl]) is not None


@pytest.mark.parametrize("gl", [None, "osmesa"], ids=["default-egl", "osmesa"])
def test_render_frames_gl_backend(gl):
    out = _run(_GL_CODE, {} if gl is None else {"MUJOCO_GL": gl}, drop=("MUJOCO_GL", "PYOPENGL_PLATFORM"))
    gl = gl or "egl"
    assert out["mujoco_gl"] == gl  # egl: set by render.py because the user had not
    assert out["shape"] == [2, 32, 40, 3] and out["dtype"] == "uint8"
    assert out["diff"] > 0, out  # the moved cube shows
    if _gl_expected(gl):
        assert out["backend"] == f"mujoco:{gl}", f"lib{GL_LIBRARY[gl]} is installed but MuJoCo fell back: {out}"
        assert not out["warnings"], out
        assert out["vs_schematic"] > 10 and out["std"] > 10, out  # a rendered scene, not the sketch
    else:  # the library is missing: the fallback, with a warning saying why
        assert out["backend"] == "schematic", out
        assert out["vs_schematic"] == 0, out
        assert len(out["warnings"]) == 1 and out["warnings"][0].startswith("no OpenGL context ("), out


def test_schematic_fallback_when_gl_fails(monkeypatch):
    """With the GL context failing (forced here): 'auto' warns once and draws exactly the schematic,
    'mujoco' raises naming the failure, and later 'auto' calls go straight to the schematic."""

    def no_gl(*_):
        raise RuntimeError("no display")

    monkeypatch.setattr(render, "_gl_renderer", no_gl)
    monkeypatch.setattr(render, "_gl_error", None)
    monkeypatch.setattr(render, "_backend", None)
    m, q = _moving_cube_qpos()
    with pytest.warns(UserWarning, match=r"no OpenGL context \(RuntimeError: no display\); drawing top-down"):
        f = render.render_frames(q, size=(24, 32))
    assert render.backend() == "schematic"
    np.testing.assert_array_equal(f, render.render_frames(q, size=(24, 32), backend="schematic"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no second warning
        np.testing.assert_array_equal(render.render_frames(q, size=(24, 32)), f)
    with pytest.raises(RuntimeError, match=r"mujoco.Renderer unavailable \(RuntimeError: no display\)"):
        render.render_frames(q, size=(24, 32), backend="mujoco")


def test_write_gif_tiles_episodes(tmp_path):
    rng = np.random.default_rng(0)
    a = rng.integers(0, 255, (3, 8, 10, 3), dtype=np.uint8)
    b = rng.integers(0, 255, (5, 8, 6, 3), dtype=np.uint8)
    path = tmp_path / "ep.gif"
    render.write_gif(path, [a, b], fps=5)
    im = Image.open(path)
    assert im.n_frames == 5 and im.size == (16, 8)
    im.seek(4)  # the shorter episode is padded with its last frame
    assert im.convert("RGB").size == (16, 8)
    render.write_gif(tmp_path / "one.gif", a)
    assert Image.open(tmp_path / "one.gif").n_frames == 3
    with pytest.raises(ValueError, match=r"frames\[1\].*\(5, 8, 6\)"):
        render.write_gif(tmp_path / "bad.gif", [a, b[..., 0]])


_RAY_CODE = """
import json, numpy as np, jax, jax.numpy as jnp, mujoco
from mujoco import mjx
from mint_jax.sim import scene
from mint_jax.sim.raycam import RayCamera
m = scene.build_model(); mx = mjx.put_model(m, impl='jax')
adr = m.jnt_qposadr[m.body_jntadr[m.body('cube_a').id]]
cds = []
for k in range(2):  # env 1: cube moved, arm bent (the wrist camera moves with it)
    d = mujoco.MjData(m); d.qpos[:] = scene.home_qpos(m)
    if k:
        d.qpos[adr:adr + 2] += [0.05, -0.1]; d.qpos[0] += 0.2; d.qpos[3] += 0.15
    mujoco.mj_forward(m, d); cds.append(d)
batch = jax.tree.map(lambda *x: jnp.stack(x), *[mjx.put_data(m, d, impl='jax') for d in cds])
out = {}
S = 16
for cam_name, method, groups in (('front', 'pinhole', (0, 3)), ('wrist', 'pinhole', (0, 3)), ('front', 'mjx', (0, 3)),
                                 ('front', 'pinhole', (3,))):  # the last: robot only, so most rays miss
    cam = RayCamera(m, cam_name, (S, S), method=method, geomgroup=groups)
    depth, gid, rgb = map(np.asarray, jax.jit(jax.vmap(cam.render, in_axes=(None, 0)))(mx, batch))
    gg = np.array(cam.geomgroup, np.uint8); hit = np.zeros(1, np.int32)
    ref_d, ref_g = np.full((2, S, S), np.inf), np.full((2, S, S), -1)
    for k, d in enumerate(cds):
        R = d.cam_xmat[cam.cam_id].reshape(3, 3)
        for p, dc in enumerate(cam.dirs_cam):
            dist = mujoco.mj_ray(m, d, d.cam_xpos[cam.cam_id], R @ dc, gg, 1, -1, hit)
            if hit[0] >= 0:
                ref_d[k, p // S, p % S], ref_g[k, p // S, p % S] = dist * -dc[2], hit[0]
    c = S // 2
    miss = gid < 0
    out[cam_name + '_' + method + ('_robot' if groups == (3,) else '')] = {
        'miss_ok': bool(np.isinf(depth[miss]).all() and (rgb[miss] == 0).all()),
        'shapes': [list(depth.shape), list(gid.shape), list(rgb.shape)],
        'dtypes': [str(depth.dtype), str(gid.dtype), str(rgb.dtype)],
        'finite_where_hit': bool(np.isfinite(depth[gid >= 0]).all()), 'hit_frac': float((gid >= 0).mean()),
        'ids': sorted(set(np.unique(gid).tolist())),
        'centre': [[float(depth[k, c, c]), float(ref_d[k, c, c])] for k in range(2)],
        'depth_agree': bool(np.allclose(np.where(gid == ref_g, depth, 0), np.where(gid == ref_g, ref_d, 0), rtol=1e-3)),
        'id_agree': float((gid == ref_g).mean()),
        'rgb_std': float(rgb.reshape(-1, 3).std(0).mean())}
out['cube_a_geom'] = m.geom('cube_a_geom').id
print('RESULT ' + json.dumps(out))
"""


def test_raycam_batch_matches_mj_ray():
    out = _run(_RAY_CODE, {"XLA_FLAGS": xla_flags("--xla_cpu_use_fusion_emitters=false"), "JAX_PLATFORMS": "cpu"})
    for key in ("front_pinhole", "wrist_pinhole", "front_mjx"):
        r = out[key]
        assert r["shapes"] == [[2, 16, 16], [2, 16, 16], [2, 16, 16, 3]], (key, r)
        assert r["dtypes"] == ["float32", "int32", "uint8"], (key, r)
        assert r["finite_where_hit"] and r["hit_frac"] > 0.5, (key, r)
        assert r["id_agree"] >= 0.95, (key, r)
        for got, ref in r["centre"]:
            assert np.isfinite(ref) and abs(got - ref) <= 0.05 * ref, (key, r["centre"])
        assert r["rgb_std"] > 5, (key, r)  # not a blank image
        assert r["miss_ok"] and r["depth_agree"], (key, r)
    assert out["cube_a_geom"] in out["front_pinhole"]["ids"]
    robot = out["front_pinhole_robot"]  # misses: depth +inf, geom id -1, black
    assert 0.02 < robot["hit_frac"] < 0.5 and -1 in robot["ids"] and robot["miss_ok"], robot
    assert robot["depth_agree"] and robot["id_agree"] >= 0.95, robot
