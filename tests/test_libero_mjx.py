"""LIBERO in MJX (`sim/libero/`): robosuite's controller in JAX against independent computations and against
robosuite itself, and the batched Warp environment against the reference simulation, step for step.

The reference is the real LIBERO stack in .venv-libero (`make libero-env`): `eval/clients/libero_export.py` writes
libero_spatial task 0's bundle with a reference rollout (10 settling no-ops, then seeded random actions) and the
ctrl robosuite commanded at every physics substep. Without .venv-libero those tests skip (a failure in CI).
Measured (2-core EPYC, 2026-12-25): over 50 env steps the Warp env's arm joints stay within 3.2e-6 rad of the
reference, the eef site within 1.1e-6 m, the fingers within 3e-8, the objects' coordinates within 8.8e-4 (while
they drop onto the table in the first steps; 3.5e-5 once at rest).
"""

import dataclasses
import subprocess

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mint_jax.sim.libero import osc
from mint_jax.sim.libero.task import LiberoTask
from tests.test_libero import libero_python

EXPORT = "mint_jax/eval/clients/libero_export.py"
STEPS = 20  # reference steps after the 10 settling ones
META = {
    "type": "OperationalSpaceController",
    "kp": [150.0] * 6,
    "kd": [24.49489742783178] * 6,
    "input_min": [-1.0] * 6,
    "input_max": [1.0] * 6,
    "output_min": [-0.05] * 3 + [-0.5] * 3,
    "output_max": [0.05] * 3 + [0.5] * 3,
    "use_delta": True,
    "position_limits": None,
    "orientation_limits": None,
    "interpolator": False,
    "initial_joint": [0.0] * 7,
    "torque_limits": [[-80.0] * 7, [80.0] * 7],
}


def test_axis_angle_rotation_matches_scipy_and_zero_is_identity():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    for v in [*rng.normal(size=(5, 3)), np.array([0.0, 0.0, 1e-3])]:
        np.testing.assert_allclose(
            osc.axis_angle_to_mat(jnp.asarray(v)), Rotation.from_rotvec(v).as_matrix(), atol=1e-6
        )
    np.testing.assert_array_equal(osc.axis_angle_to_mat(jnp.zeros(3)), np.eye(3))


def test_orientation_error_is_the_small_rotation_between_the_two():
    """For a small rotation R by w: orientation_error(R @ C, C) = w (to first order), 0 for equal ones."""
    from scipy.spatial.transform import Rotation

    current = Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix()
    w = np.array([1e-3, -2e-3, 5e-4])
    err = osc.orientation_error(jnp.asarray(Rotation.from_rotvec(w).as_matrix() @ current), jnp.asarray(current))
    np.testing.assert_allclose(err, w, rtol=1e-3, atol=1e-7)
    np.testing.assert_allclose(osc.orientation_error(jnp.asarray(current), jnp.asarray(current)), 0.0, atol=1e-7)


def test_actions_scale_to_the_output_range_and_zero_rotations_keep_the_goal():
    p = osc.OSCParams.from_meta(META)
    np.testing.assert_allclose(osc.scale_action(jnp.array([1.0, -2.0, 0.5, 0.1, 0.0, 1.0]), p),
                               [0.05, -0.05, 0.025, 0.05, 0.0, 0.5], atol=1e-7)  # fmt: skip
    kept = jnp.asarray(np.diag([1.0, -1.0, -1.0]))
    pos, mat = osc.new_goal(jnp.array([0.2, 0, 0, 0, 0, 0.0]), jnp.ones(3), jnp.eye(3), kept, p)
    np.testing.assert_allclose(pos, [1.01, 1.0, 1.0], atol=1e-7)
    np.testing.assert_array_equal(mat, kept)  # all rotation deltas exactly 0: the old goal orientation stays
    _, mat = osc.new_goal(jnp.array([0, 0, 0, 0, 0, 1.0]), jnp.zeros(3), jnp.eye(3), kept, p)
    np.testing.assert_allclose(mat, osc.axis_angle_to_mat(jnp.array([0, 0, 0.5])), atol=1e-7)


def test_the_gripper_moves_its_state_by_its_speed_per_substep_and_saturates():
    g = osc.GripperParams.from_meta({"type": "PandaGripper", "ctrlrange": [[0.0, 0.04], [-0.04, 0.0]], "speed": 0.01})
    s = jnp.zeros(2)
    for _ in range(25):
        s, ctrl = osc.gripper_step(s, 0.7, g)  # close: only the sign counts
    np.testing.assert_allclose(s, [-0.25, 0.25], atol=1e-6)
    np.testing.assert_allclose(ctrl, [0.015, -0.015], atol=1e-7)
    for _ in range(300):
        s, ctrl = osc.gripper_step(s, -1.0, g)
    np.testing.assert_allclose(ctrl, [0.04, -0.04], atol=1e-7)  # fully open, clipped at the ctrl range


def test_controllers_the_backend_does_not_implement_are_refused(tmp_path):
    for bad, message in (({"type": "JointPositionController"}, "OSC_POSE"), ({"interpolator": True}, "interpolator"),
                         ({"position_limits": [[0] * 3, [1] * 3]}, "limits")):  # fmt: skip
        with pytest.raises(ValueError, match=message):
            osc.OSCParams.from_meta({**META, **bad})
    with pytest.raises(ValueError, match="PandaGripper"):
        osc.GripperParams.from_meta({"type": "Robotiq85Gripper"})
    with pytest.raises(FileNotFoundError, match="not a LIBERO task bundle .*scene.xml"):
        LiberoTask.load(tmp_path)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> LiberoTask:
    """libero_spatial task 0 exported by the reference in .venv-libero, with a reference rollout and goal states."""
    python = libero_python()
    out = tmp_path_factory.mktemp("libero_mjx")
    r = subprocess.run(
        [str(python), EXPORT, "--suite", "libero_spatial", "--tasks", "0", "--reference-steps", str(STEPS),
         "--goal-states", "--out", str(out)],
        capture_output=True, text=True, timeout=900, check=False,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
    return LiberoTask.load(out / "task0")


def _view(task: LiberoTask, m, d, site, qi):
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, site)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return dict(ee_pos=d.site_xpos[site].copy(), ee_mat=d.site_xmat[site].reshape(3, 3).copy(), j_pos=jp[:, qi],
                j_ori=jr[:, qi], mass=full[np.ix_(qi, qi)], bias=d.qfrc_bias[qi].copy(), q=d.qpos[qi].copy(),
                qd=d.qvel[qi].copy())  # fmt: skip


def test_the_controller_commands_what_robosuite_commanded(bundle):
    """The reference's own substep ctrl replayed in MuJoCo C (which then follows the reference's states): at every
    substep our torques and gripper ctrl, from that state, equal robosuite's, including its first env step on the
    view from the reset (`first_step`) and the sparse mass matrix's arm block (`mass_index`)."""
    task, ref = bundle, bundle.reference()
    m, c = task.model, task.meta["controller"]
    d = mujoco.MjData(m)
    x = ref["init_state"]
    d.time, d.qpos[:], d.qvel[:] = x[0], x[1 : 1 + m.nq], x[1 + m.nq :]
    site, qi = task.id("site", c["eef_site"]), np.asarray(c["qvel_index"])
    stale = {k: np.asarray(v) for k, v in c["first_step"].items() if k != "fresh"}
    goal_mat, grip = jnp.asarray(c["goal_ori"]), jnp.asarray(task.meta["gripper"]["action_state"])
    torques = jax.jit(lambda v, gp, gm: osc.torques(gp, gm, **v, p=task.osc))
    sub = task.substeps
    worst_tau = worst_grip = 0.0
    for i, commanded in enumerate(ref["ctrl"]):
        t = i // sub
        mujoco.mj_forward(m, d)
        view = _view(task, m, d, site, qi)
        if i == 0:
            dense = np.zeros((m.nv, m.nv))
            mujoco.mj_fullM(m, d, dense)
            block = np.where(task.mass_index > 0, d.M[np.maximum(task.mass_index - 1, 0)], 0.0)
            np.testing.assert_allclose(block, dense[np.ix_(qi, qi)], atol=1e-12)
        if i == 0 and not c["first_step"]["fresh"]:
            view = {**view, **stale}
        if i % sub == 0:
            first = {**view, **stale} if t == 0 and not c["first_step"]["fresh"] else view
            goal_pos, goal_mat = osc.new_goal(jnp.asarray(ref["actions"][t][:6]), first["ee_pos"], first["ee_mat"],
                                              goal_mat, task.osc)  # fmt: skip
        tau = np.asarray(torques(view, goal_pos, goal_mat))
        grip, gctrl = osc.gripper_step(grip, ref["actions"][t][6], task.gripper)
        worst_tau = max(worst_tau, np.abs(tau - commanded[c["actuators"]]).max())
        worst_grip = max(worst_grip, np.abs(np.asarray(gctrl) - commanded[task.meta["gripper"]["actuators"]]).max())
        d.ctrl[:] = commanded
        mujoco.mj_step(m, d)
    assert len(ref["ctrl"]) == (STEPS + 10) * sub
    assert worst_tau < 1e-3, worst_tau  # N m, of torques up to tens
    assert worst_grip < 1e-6, worst_grip


def test_the_warp_env_follows_the_reference_step_for_step(bundle):
    """From the reference's init state under its actions, two envs at once (the same episode twice): joints, eef
    site, fingers, objects and the gripper's state stay at the reference's."""
    from mint_jax.sim.libero.env import LiberoEnv

    task, ref = bundle, bundle.reference()
    env = LiberoEnv(task)
    s = jax.jit(env.reset)(np.stack([ref["init_state"]] * 2))
    step = jax.jit(env.step)
    worst = dict(arm=0.0, eef=0.0, fingers=0.0, objects=0.0, grip=0.0)
    for t, a in enumerate(ref["actions"]):
        s = step(s, np.stack([a, a]))
        q, obs = np.asarray(s.data.qpos), env.observation(s)
        for k, ours, theirs in (
            ("arm", q[:, :7], ref["qpos"][t + 1, :7]),
            ("fingers", q[:, 7:9], ref["qpos"][t + 1, 7:9]),
            ("objects", q[:, 9:], ref["qpos"][t + 1, 9:]),
            ("eef", np.asarray(obs["eef_pos"]), ref["eef_pos"][t + 1]),
            ("grip", np.asarray(s.grip), ref["grip_action"][t + 1]),
        ):
            worst[k] = max(worst[k], float(np.abs(ours - theirs).max()))
    print(f"\nworst deviation over {len(ref['actions'])} steps: {worst}")
    assert worst["arm"] < 2e-5 and worst["eef"] < 1e-5 and worst["fingers"] < 1e-6, worst
    assert worst["objects"] < 3e-3 and worst["grip"] < 1e-5, worst
    assert int(s.steps[0]) == len(ref["actions"])
    with pytest.raises(ValueError, match="Warp backend only"):
        LiberoEnv(task, impl="jax")


def test_a_portable_bundle_has_the_same_physics_without_the_asset_paths(bundle, tmp_path):
    """`write_portable`: the model as a texture-free binary (no absolute paths into .venv-libero), the same physics
    (`model_digest`), init states and reference."""
    from mint_jax.sim.libero.task import model_digest, write_portable

    out = write_portable(bundle, tmp_path / "task0")
    assert not (out / "scene.xml").exists() and (out / "scene.mjb.xz").stat().st_size < 40e6
    moved = LiberoTask.load(out)
    assert model_digest(moved.model) == model_digest(bundle.model) and moved.model.ntex < bundle.model.ntex
    np.testing.assert_array_equal(moved.init_states, bundle.init_states)
    np.testing.assert_array_equal(moved.reference()["ctrl"], bundle.reference()["ctrl"])


@pytest.fixture(scope="module")
def goal_bundles(tmp_path_factory) -> dict:
    """(suite, task) -> its bundle with goal states only, exported on first use."""
    python, out, made = libero_python(), tmp_path_factory.mktemp("libero_goals"), {}

    def get(suite: str, task: int) -> LiberoTask:
        if (suite, task) not in made:
            where = out / suite
            r = subprocess.run(
                [str(python), EXPORT, "--suite", suite, "--tasks", str(task), "--goal-states", "--out", str(where)],
                capture_output=True, text=True, timeout=900, check=False,
            )  # fmt: skip
            assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
            made[suite, task] = LiberoTask.load(where / f"task{task}")
        return made[suite, task]

    return get


@pytest.mark.parametrize(
    "suite, task, names, verdicts",
    [
        ("libero_spatial", 0, ["init", "on", "off_centre", "above"], [False, True, False, False]),
        ("libero_object", 0, ["init", "in", "beside"], [False, True, False]),
        ("libero_goal", 0, ["init", "open_holds", "open_fails"], [False, True, False]),
        ("libero_goal", 7, ["init", "turnon_holds", "turnon_fails"], [False, True, False]),
    ],
)
def test_the_goal_check_agrees_with_the_benchmarks_own(suite, task, names, verdicts, bundle, goal_bundles):
    """libero_spatial 0 (On bowl plate): the bowl settled on the plate, 6 cm off its centre, held 10 cm above it (no
    contact), the init state; libero_object 0 (In soup basket_region): the soup at the region's centre, 10 cm beside
    it; libero_goal 0 (Open the middle drawer) and 7 (TurnOn the stove): the joint inside and just outside where
    LIBERO's test holds. Each batch in one call: our check says what LIBERO's `check_success` said of each."""
    from mint_jax.sim.libero.env import LiberoEnv
    from mint_jax.sim.libero.goals import GoalCheck

    bundle = bundle if (suite, task) == ("libero_spatial", 0) else goal_bundles(suite, task)
    with np.load(bundle.dir / "goal_states.npz") as z:
        states, reference, found = z["states"], z["success"], list(z["names"])
    assert found == names and reference.tolist() == verdicts
    env = LiberoEnv(bundle)
    s = jax.jit(env.reset)(states)
    np.testing.assert_array_equal(np.asarray(jax.jit(GoalCheck(bundle))(s.data)), reference)
    other = dataclasses.replace(bundle, meta={**bundle.meta, "goal": [["open", "wooden_cabinet_1_top_region"]]})
    with pytest.raises(NotImplementedError, match="reference backend"):
        GoalCheck(other)
