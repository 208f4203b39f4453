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
    r = subprocess.run(
        [sys.executable, "-m", "tests.sim_worker", *args],
        cwd=REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT ") :])


def test_mjx_matches_mujoco_c():
    out = _worker("agreement")
    assert out["arm_motion"] > 0.003  # the arm really moved
    assert out["arm_diff"] < 1e-5 and out["finger_diff"] < 1e-4, out
    assert out["cube_diff"] < 1e-3, out  # resting cubes: box-plane contacts
    # the default scene is uncapped; `max_contact_points` caps MJX's contact set (MuJoCo C ignores it)
    assert out["max_contact_points"] == -1 and out["contacts"] == 32 and out["contacts_capped"] == 12, out


def test_warp_backend_matches_mujoco_c_and_runs_the_evaluator():
    try:
        import warp  # noqa: F401
    except ImportError as e:  # a failure, not a skip: `make test` installs it
        pytest.fail(
            f"warp-lang is not installed ({e}); MJX's Warp backend needs it: pip install -e '.[test,warp]' "
            "(make test does)"
        )
    out = _worker("warp")
    # Warp follows MuJoCo C even where the wrist servos saturate; MJX-JAX drifts there (see mjx_vs_c)
    assert out["warp_vs_c"] < 5e-4, out  # float32 kernels vs float64 C, over 3 control steps
    assert out["jax_vs_c"] > 10 * out["warp_vs_c"], out
    # auto-reset's per-env select: env 0 takes the fresh state, env 1 keeps its own; Warp's contact
    # arrays (shared by the batch) have no env axis and are kept
    assert out["where_picks"] and out["leaves_without_env_axis"] > 0, out
    assert out["eval_steps"] == 4 and out["eval_finite"], out


# (attempts per task, least successes) per physics. MuJoCo C is the harder one for the pick experts (its box-box
# contacts hold a cube less than MJX-JAX's): on seed 7 with 16 attempts stack 14, stack_far 12, every other task
# 14-16 (2026-12-24); its episodes are cheap, so it gets 16. MJX-JAX: 8 attempts, 7 or 8 successes each.
EXPERT_BAR = {"c": (16, 12), "jax": (8, 7)}


@pytest.fixture(scope="module", params=["c", "jax"])
def expert_run(tmp_path_factory, request):
    """The experts on both physics the demonstrations are made in: MuJoCo C (a CPU's default) and MJX-JAX (an
    accelerator's)."""
    out = tmp_path_factory.mktemp(f"demos_{request.param}")
    n = EXPERT_BAR[request.param][0]
    return _worker("experts", str(n), "7", ",".join(tasks.TASKS), str(out), request.param), out, request.param


def test_experts_solve_every_task(expert_run):
    res, _, impl = expert_run
    attempts, least = EXPERT_BAR[impl]
    assert set(res["stats"]) == set(tasks.TASKS)
    for name, st in res["stats"].items():
        assert st["attempts"] == attempts
        assert st["successes"] >= least, (impl, name, st)
    assert 8 in res["phases_seen"]["push"] and 6 in res["phases_seen"]["place"]


def test_dart_noise_perturbs_the_states_not_the_labels():
    from mint_jax.errors import ConfigError
    from mint_jax.sim import demos
    from mint_jax.sim.control import MAX_DPOS

    with pytest.raises(ConfigError, match="noise must be in"):
        demos.collect(["lift"], 1, noise=0.1)
    out = _worker("noise", "4", "3", "0.006")
    clean, noisy = out["clean"], out["noisy"]
    assert clean["stats"]["successes"] == 4 and noisy["stats"]["successes"] >= 3, out["noisy"]["stats"]
    s0, a0 = np.array(clean["state"][0]), np.array(clean["action"][0])
    s1, a1 = np.array(noisy["state"][0]), np.array(noisy["action"][0])
    # same layout and first label (the expert saw the same first state); then the executed noise moves
    # the arm off the clean path, and the labels are the expert's responses (clipped as it clips)
    np.testing.assert_allclose(s1[0], s0[0], atol=1e-6)
    np.testing.assert_allclose(a1[0], a0[0], atol=1e-6)
    n = min(len(s0), len(s1))
    assert np.abs(s1[1:n, :3] - s0[1:n, :3]).max() > 2e-3
    assert np.abs(a1[:, :3]).max() <= MAX_DPOS + 1e-6


def test_demos_round_trip_through_the_data_layer(expert_run):
    from mint_jax.data._tf import tfds
    from mint_jax.data.config import DatasetSpec
    from mint_jax.data.dataset import open_dataset

    res, out, _ = expert_run
    ds = open_dataset(DatasetSpec(str(out)))
    assert ds.layout.name == "mint_sim"
    ref = np.load(out / "episodes.npz")
    builder = tfds.builder_from_directory(str(out / "1.0.0"))
    read = list(tfds.as_numpy(builder.as_dataset(split="train")))
    assert len(read) == res["written"] == 2 * len(tasks.TASKS)
    by_path = {e["episode_metadata"]["file_path"].decode(): e for e in read}
    for i, task in enumerate(ref["tasks"]):
        ep = by_path[f"mint_sim/{task}/{i:06d}"]
        steps = list(ep["steps"])  # RLDS: steps are a nested dataset (numpy-iterable here)
        assert ep["episode_metadata"]["task"].decode() == task
        np.testing.assert_array_equal(np.stack([s["observation"]["state"] for s in steps]), ref[f"{i}_state"])
        np.testing.assert_array_equal(np.stack([s["action"] for s in steps]), ref[f"{i}_action"])
        np.testing.assert_array_equal(np.array([s["phase"] for s in steps]), ref[f"{i}_phase"])
        last = np.array([s["is_last"] for s in steps])
        assert last[-1] and not last[:-1].any()
        assert steps[0]["language_instruction"].decode() == tasks.get_task(task).instruction
    # the training loader: canonical actions (gripper in [0, 1]), the 16-D state, chunks of H
    from mint_jax.data.config import DataConfig
    from mint_jax.data.pipeline import Loader

    cfg = DataConfig(
        datasets=(DatasetSpec(str(out)),),
        horizon=8,
        batch_size=8,
        cameras=(),
        shuffle=False,
        repeat=False,
        short_episodes="pad",
        normalization="none",
    )
    batch = next(iter(Loader(cfg)))
    assert batch["state"].shape == (8, tasks.STATE_DIM) and batch["actions"].shape == (8, 8, 7)
    s0, n = int(batch["step"][0]), len(ref["tasks"])
    assert any(
        np.allclose(batch["actions"][0], ref[f"{i}_action"][s0 : s0 + 8], atol=1e-6)
        for i in range(n)
        if len(ref[f"{i}_action"]) >= s0 + 8
    )


def _state(grip, opening, a, b, target):
    grip, a = np.asarray(grip, np.float32), np.asarray(a, np.float32)
    return np.concatenate([grip, [opening], a, b, target, a - grip]).astype(np.float32)


def test_success_detection_on_hand_set_states():
    h = tasks.CUBE_HALF
    t = [0.6, -0.1, 0.0]
    far = [0.4, 0.2, h]

    def ok(name, s):
        t = tasks.get_task(name)
        return bool(tasks.success(t.kind_id, s, t.swap_cubes))

    assert ok("lift", _state([0.5, 0, 0.15], 0.04, [0.5, 0, 0.13], far, t))
    assert not ok("lift", _state([0.5, 0, 0.15], 0.04, [0.5, 0, h], far, t))
    assert ok("place", _state([0.6, -0.1, 0.12], 0.08, [0.61, -0.09, h], far, t))
    assert not ok("place", _state([0.6, -0.1, 0.12], 0.08, [0.66, -0.1, h], far, t))  # 6 cm off
    assert not ok("place", _state([0.6, -0.1, 0.03], 0.0, [0.6, -0.1, 0.05], far, t))  # still held up
    assert ok("push", _state([0.55, -0.1, h], 0.0, [0.63, -0.1, h], far, t))
    assert not ok("push", _state([0.55, -0.1, h], 0.0, [0.66, -0.1, h], far, t))
    b = [0.5, 0.1, h]
    assert ok("stack", _state([0.5, 0.1, 0.15], 0.08, [0.505, 0.1, 3 * h], b, t))
    assert not ok("stack", _state([0.5, 0.1, 0.15], 0.08, [0.53, 0.1, 3 * h], b, t))  # 3 cm off
    assert not ok("stack", _state([0.5, 0.1, 3 * h], 0.03, [0.5, 0.1, 3 * h], b, t))  # not released
    # a new combination: the green cube on the target
    assert ok("place_green", _state([0.6, -0.1, 0.12], 0.08, far, [0.61, -0.09, h], t))
    assert not ok("place_green", _state([0.6, -0.1, 0.12], 0.08, [0.61, -0.09, h], far, t))
    with pytest.raises(Exception, match="unknown task"):
        tasks.get_task("juggle")


def test_grasp_and_release_end_on_the_fingers_not_a_step_count():
    """The expert's holds end on the finger opening the state shows: a cloned policy, which sees only
    the state, can then tell when to lift / retreat (a timed hold made it wait without end)."""
    h = tasks.CUBE_HALF
    cube, far, t = [0.5, 0.0, h], [0.4, 0.2, h], [0.6, -0.1, 0.0]
    at_cube = [0.5, 0.0, h - 0.007]

    def nxt(phase, opening, t_in_phase=0, kind=tasks.PLACE):
        s = _state(at_cube, opening, cube, far, t)
        return int(tasks.expert_action(kind, s, phase, t_in_phase)[1])

    assert nxt(2, 0.080) == 2 and nxt(2, 0.060) == 2  # closing: hold
    assert nxt(2, 0.036) == 3 and nxt(2, 0.036, kind=tasks.LIFT) == 3  # closed on the cube: lift, at once
    assert nxt(6, 0.050) == 6 and nxt(6, 0.075) == 7  # opening / open: retreat
    # the timeout still moves a hold on whose fingers never get there
    assert nxt(2, 0.060, tasks.HOLD_TIMEOUT) == 3 and nxt(6, 0.050, tasks.HOLD_TIMEOUT) == 7
    # and the gripper command is the hold's (closed while grasping, open while releasing)
    s = _state(at_cube, 0.06, cube, far, t)
    assert float(tasks.expert_action(tasks.PLACE, s, 2, 0)[0][6]) == 0.0
    assert float(tasks.expert_action(tasks.PLACE, s, 6, 0)[0][6]) == 1.0


def test_controller_holds_on_zero_and_moves_on_command():
    """`control.arm_ctrl` (the MJX controller) stepped with MuJoCo C: a zero action holds the grip site
    (the gravity feed-forward; without it the arm sagged ~6 cm in 1 s), and +1 cm/step in x moves it in x."""
    import jax
    import mujoco
    from mujoco import mjx

    from mint_jax.sim import control, scene

    m = scene.build_model()
    mx, ids = mjx.put_model(m), control.Ids(m)
    d = mujoco.MjData(m)
    d.qpos[:] = scene.home_qpos(m)
    d.ctrl[:7], d.ctrl[7] = d.qpos[:7], 255.0
    mujoco.mj_forward(m, d)
    ctrl = jax.jit(lambda dx, a: control.arm_ctrl(mx, dx, ids, a))

    def run(action, steps):
        for _ in range(steps):
            d.ctrl[:] = np.asarray(ctrl(mjx.put_data(m, d), np.asarray(action, np.float32)))
            for _ in range(control.SUBSTEPS):
                mujoco.mj_step(m, d)
        return d.site_xpos[ids.grip_site].copy()

    g0 = d.site_xpos[ids.grip_site].copy()
    g1 = run([0, 0, 0, 0, 0, 0, 1], 20)
    assert np.abs(g1 - g0).max() < 1e-3, g1 - g0  # held within 1 mm for 1 s
    g2 = run([0.01, 0, 0, 0, 0, 0, 1], 10)
    assert 0.02 < g2[0] - g1[0] < 0.1 and np.abs(g2[1:] - g1[1:]).max() < 5e-3, g2 - g1


def test_slow_cpu_mjx_warns(monkeypatch):
    """jax 0.10 on CPU without the fusion-emitter flag: MJX would run ~500x slower, so the env warns."""
    import warnings

    from mint_jax.sim import flags

    monkeypatch.setenv("XLA_FLAGS", "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        flags.warn_if_slow_cpu()
    slow = [w for w in caught if issubclass(w.category, RuntimeWarning) and flags.FLAG in str(w.message)]
    import jax

    assert len(slow) == (1 if flags._jaxlib_below(0, 11) and jax.default_backend() == "cpu" else 0)
    monkeypatch.setenv("XLA_FLAGS", flags.FLAG)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        flags.warn_if_slow_cpu()
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)]
