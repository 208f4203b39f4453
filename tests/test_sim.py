"""MJX tabletop tasks: MJX vs MuJoCo C agreement, the scripted experts solve every task over many
seeds, success detection on hand-set states. MJX runs in a subprocess (tests/sim_worker.py) with the
XLA:CPU flag it needs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mint_jax.sim import tasks
from tests.fixtures import REPO_ROOT


def _worker(*args, timeout=900):
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_use_fusion_emitters=false", "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-m", "tests.sim_worker", *args], cwd=REPO_ROOT, env=env,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def test_mjx_matches_mujoco_c():
    out = _worker("agreement")
    assert out["arm_motion"] > 0.003  # the arm really moved
    assert out["arm_diff"] < 1e-5 and out["finger_diff"] < 1e-4, out
    assert out["cube_diff"] < 1e-3, out  # resting cubes: box-plane contacts


def test_experts_solve_every_task():
    out = _worker("experts", "16", "7", ",".join(tasks.DEFAULT_SUITE))
    for name, r in out.items():
        rate = np.mean(r["success"])
        assert rate >= 0.9, (name, rate, r["success"])
    assert 8 in out["push"]["phases_seen"] and 6 in out["place"]["phases_seen"]


def _state(grip, opening, a, b, target):
    grip, a = np.asarray(grip, np.float32), np.asarray(a, np.float32)
    return np.concatenate([grip, [opening], a, b, target, a - grip]).astype(np.float32)


def test_success_detection_on_hand_set_states():
    h = tasks.CUBE_HALF
    t = [0.6, -0.1, 0.0]
    far = [0.4, 0.2, h]
    ok = lambda name, s: bool(tasks.success(tasks.get_task(name), s))  # noqa: E731
    assert ok("lift", _state([0.5, 0, 0.15], 0.04, [0.5, 0, 0.13], far, t))
    assert not ok("lift", _state([0.5, 0, 0.15], 0.04, [0.5, 0, h], far, t))
    assert ok("place", _state([0.6, -0.1, 0.12], 0.08, [0.61, -0.09, h], far, t))
    assert not ok("place", _state([0.6, -0.1, 0.12], 0.08, [0.66, -0.1, h], far, t))      # 6 cm off
    assert not ok("place", _state([0.6, -0.1, 0.03], 0.0, [0.6, -0.1, 0.05], far, t))     # still held up
    assert ok("push", _state([0.55, -0.1, h], 0.0, [0.63, -0.1, h], far, t))
    assert not ok("push", _state([0.55, -0.1, h], 0.0, [0.66, -0.1, h], far, t))
    b = [0.5, 0.1, h]
    assert ok("stack", _state([0.5, 0.1, 0.15], 0.08, [0.505, 0.1, 3 * h], b, t))
    assert not ok("stack", _state([0.5, 0.1, 0.15], 0.08, [0.53, 0.1, 3 * h], b, t))       # 3 cm off
    assert not ok("stack", _state([0.5, 0.1, 3 * h], 0.03, [0.5, 0.1, 3 * h], b, t))       # not released
    with pytest.raises(Exception, match="unknown task"):
        tasks.get_task("juggle")
