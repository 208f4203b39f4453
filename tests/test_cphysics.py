"""MuJoCo C physics in the jitted loops (`sim/cphysics.py`, `TabletopEnv(impl='c')`): the callback steps exactly as
plain MuJoCo C does, its derived fields are MuJoCo's, the controller gets the same Jacobian as `mjx.jac`, and the
pieces built on it (vmap, scan, the demos, the evaluator) run. No MJX physics is compiled here: fast."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mint_jax.sim import control, cphysics, scene
from mint_jax.sim.env import TabletopEnv, default_impl, mujoco_c_rollout, resolve_impl


@pytest.fixture(scope="module")
def env():
    return TabletopEnv(["lift", "push"], impl="c")


def _reset(env, n=2, seed=0):
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    return jax.jit(jax.vmap(env.reset))(keys, jnp.arange(n) % len(env.tasks))


def test_the_callback_steps_as_plain_mujoco_c(env):
    """Fixed servo targets: `cphysics.step` (jitted, vmapped over 2 envs, scanned over 12 control steps) against
    `mujoco_c_rollout` (float64 MjData, never leaving C): equal up to the float32 round trip of the state."""
    s = _reset(env)
    q0 = np.asarray(s.pipeline_state.qpos)
    rng = np.random.default_rng(0)
    steps = 12
    ctrls = np.concatenate(
        [q0[None, :, :7] + np.cumsum(rng.normal(scale=0.01, size=(steps, 2, 7)), 0), np.full((steps, 2, 1), 0.0)], 2
    ).astype(np.float32)  # the arm moves and the gripper closes (finger contacts)

    def body(d, c):
        d = cphysics.step(env.mj_model, d.replace(ctrl=c), control.SUBSTEPS)
        return d, d.qpos

    _, qs = jax.jit(lambda d, c: jax.lax.scan(body, d, c))(
        jax.tree.map(lambda x: x, s.pipeline_state), jnp.asarray(ctrls)
    )
    qs = np.asarray(qs)
    for i in range(2):
        ref = mujoco_c_rollout(env, q0[i], ctrls[:, i])
        assert np.abs(ref[-1, :7] - q0[i, :7]).max() > 0.01  # the arm really moved
        np.testing.assert_allclose(qs[:, i], ref, atol=2e-5)


def test_derived_fields_are_mujocos_and_the_jacobian_is_mjxs(env):
    """After `forward`: positions, frames and bias forces equal MjData's after mj_forward, and the grip Jacobian
    the controller uses equals `mjx.jac` on the same state (the MJX controller's own)."""
    from mujoco import mjx

    s = jax.jit(env.reset)(jax.random.PRNGKey(3), 1)
    d = s.pipeline_state
    m = env.mj_model
    md = mujoco.MjData(m)
    md.qpos[:], md.ctrl[:], md.mocap_pos[:] = np.asarray(d.qpos), np.asarray(d.ctrl), np.asarray(d.mocap_pos)
    mujoco.mj_forward(m, md)
    np.testing.assert_allclose(np.asarray(d.xpos), md.xpos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.site_xpos), md.site_xpos, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.site_xmat).reshape(-1, 9), md.site_xmat, atol=1e-6)
    np.testing.assert_allclose(np.asarray(d.qfrc_bias), md.qfrc_bias, atol=1e-5)
    mx = mjx.put_model(m)
    jacp, jacr = mjx.jac(mx, mjx.put_data(m, md), md.site_xpos[env.ids.grip_site], env.ids.hand_body)
    ref = np.concatenate([np.asarray(jacp)[:7].T, np.asarray(jacr)[:7].T])
    np.testing.assert_allclose(np.asarray(control.grip_jacobian(env.mjx_model, d, env.ids)), ref, atol=1e-5)
    # the observation reads the same quantities
    obs = np.asarray(s.obs)
    np.testing.assert_allclose(obs[:3], md.site_xpos[env.ids.grip_site], atol=1e-6)


def test_env_step_is_the_mjx_controller_on_mujoco_c(env):
    """`env.step` on impl 'c' = the MJX controller (`arm_ctrl` with `mjx.jac`) applied to an MjData stepped by
    hand: the same servo targets, the same next state."""
    from mujoco import mjx

    m, ids = env.mj_model, env.ids
    s = jax.jit(env.reset)(jax.random.PRNGKey(1), 0)
    md = mujoco.MjData(m)
    d = s.pipeline_state
    md.qpos[:], md.ctrl[:], md.mocap_pos[:] = np.asarray(d.qpos), np.asarray(d.ctrl), np.asarray(d.mocap_pos)
    mujoco.mj_forward(m, md)
    mx = mjx.put_model(m)
    ctrl_of = jax.jit(lambda dx, a: control.arm_ctrl(mx, dx, ids, a))
    step = jax.jit(env.step)
    action = jnp.array([0.01, -0.01, -0.02, 0.0, 0.0, 0.05, 0.0])
    for _ in range(3):
        md.ctrl[:] = np.asarray(ctrl_of(mjx.put_data(m, md), action))
        for _ in range(control.SUBSTEPS):
            mujoco.mj_step(m, md)
        s = step(s, action)
        np.testing.assert_allclose(np.asarray(s.pipeline_state.ctrl), md.ctrl, atol=1e-3)
        np.testing.assert_allclose(np.asarray(s.pipeline_state.qpos), md.qpos, atol=1e-4)


def test_demos_on_mujoco_c_are_deterministic_and_solve_the_tasks():
    """`collect(impl='c')` twice: the same episodes; every expert succeeds on this seed."""
    from mint_jax.sim import demos

    runs = [demos.collect(["lift", "stack"], 3, seed=0, batch_envs=6, progress=False, impl="c") for _ in range(2)]
    (eps, stats), (eps2, _) = runs
    assert stats == {"lift": {"attempts": 3, "successes": 3}, "stack": {"attempts": 3, "successes": 3}}, stats
    assert len(eps) == len(eps2) == 6
    for a, b in zip(eps, eps2):
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.action, b.action)


def test_auto_picks_c_on_a_cpu_and_the_evaluator_runs_all_envs_in_one_call():
    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import EvalConfig

    assert jax.default_backend() == "cpu"
    assert default_impl() == "c" and resolve_impl("auto") == "c" and resolve_impl("jax") == "jax"
    with pytest.raises(ValueError, match="physics impl must be one of"):
        resolve_impl("bullet")
    with pytest.raises(ValueError, match="physics impl must be one of"):
        TabletopEnv("lift", impl="bullet")
    with pytest.raises(ConfigError, match="impl must be one of"):
        EvalConfig(tasks=("lift",), impl="bullet")
    cfg = EvalConfig(tasks=("lift", "push"), num_envs=40, episodes_per_task=2)
    assert cfg.impl == "c" and cfg.batch() == 40  # results.json records the physics that ran
    assert EvalConfig(tasks=("lift",), num_envs=40, episodes_per_task=2, impl="jax").batch() == 16


def test_the_evaluator_on_mujoco_c():
    """The scripted expert as the actor (the oracle: its chunks are rolled out ahead in copies of the envs, through
    the same callback) solves lift in a whole evaluation; a tiny random policy runs one segment of the loop."""
    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from tests.tiny import sim_policy

    policy = sim_policy()
    cfg = EvalConfig(tasks=("lift",), num_envs=1, episodes_per_task=1, segment=30, actor="expert", impl="c")
    res = Evaluator(policy, cfg).run(progress=False)
    assert res["config"]["impl"] == "c"
    assert res["tasks"]["lift"]["episodes"] == 1 and res["average_success"] == 1.0, res["tasks"]
    ev = Evaluator(policy, EvalConfig(tasks=("lift", "push"), num_envs=2, episodes_per_task=1, segment=4))
    carry = jax.block_until_ready(ev.segment(ev.init_carry(0)))
    assert ev.cfg.impl == "c" and ev.nb == 2
    assert int(np.asarray(carry.env.info["t"]).min()) == 4 and np.isfinite(np.asarray(carry.env.obs)).all()
    assert scene.GRIP_STIFFNESS > 1


def _grip_site(env, qpos):
    d = mujoco.MjData(env.mj_model)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(env.mj_model, d)
    return d.site_xpos[env.ids.grip_site].copy()


def test_replay_plays_the_demonstration_open_loop_then_holds():
    """`actor='replay'`: each env executes its task's demonstration at the episode step (no plan, no ensembler), then
    stands still with the demonstration's last gripper command. A demonstration that only moves up lifts the grip
    site by what the controller allows per step; an all-zero one leaves the arm where it started."""
    from types import SimpleNamespace

    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import EvalConfig, Evaluator, replayed_action
    from mint_jax.sim.control import MAX_DPOS
    from tests.tiny import sim_policy

    demo = np.zeros((2, 3, 7), np.float32)  # 2 tasks, 3 steps
    demo[:, :, 2], demo[0, :, 6], demo[1, :, 6] = 0.5, 1.0, -1.0
    loop = SimpleNamespace(replay=jnp.asarray(demo))
    got = np.asarray(replayed_action(loop, jnp.array([0, 1, 1]), jnp.array([1, 2, 7])))
    np.testing.assert_array_equal(got[:2], demo[[0, 1], [1, 2]])  # inside the demonstration: its row
    np.testing.assert_array_equal(got[2], [0, 0, 0, 0, 0, 0, -1])  # past its end: still, its last gripper

    policy, steps = sim_policy(), 10
    up = np.zeros((steps, 7), np.float32)
    up[:, 2], up[:, 6] = 1.0, 1.0  # full speed up, gripper open
    cfg = EvalConfig(tasks=("lift",), num_envs=1, episodes_per_task=1, segment=60, actor="replay", impl="c")
    with pytest.raises(ConfigError, match="actor 'replay': no demonstration for task"):
        Evaluator(policy, cfg, demos={"push": up})
    grip = {}
    for name, actions in (("up", up), ("still", up * [0, 0, 0, 0, 0, 0, 1])):
        ev = Evaluator(policy, cfg, demos={"lift": actions})
        res = ev.run(progress=False)
        assert res["recorded"][0]["intent_tokens"] == [[-1]] * res["recorded"][0]["length"]  # nothing planned
        qpos = res["_frames"][0]  # (T, Q) the recorded env's first episode
        grip[name] = np.stack([_grip_site(ev.env, q) for q in qpos[: res["_frame_lengths"][0]]])
    assert res["tasks"]["lift"]["success_rate"] == 0.0
    rise = grip["up"][steps] - grip["up"][0]
    assert rise[2] > 0.25 * steps * MAX_DPOS and np.abs(rise[:2]).max() < 0.01, rise  # the servo lags the command
    np.testing.assert_allclose(grip["up"][-1], grip["up"][steps + 2], atol=2e-3)  # then it holds
    np.testing.assert_allclose(grip["still"], grip["still"][:1].repeat(len(grip["still"]), 0), atol=2e-3)


def test_anchored_layouts_start_around_the_given_scene():
    """`layouts` + `layout_jitter`: every episode's objects start within +- jitter of its task's anchor (x and y);
    without them, anywhere in the task's range. Bad anchors are refused."""
    from mint_jax.errors import ConfigError
    from mint_jax.sim import tasks as sim_tasks

    anchors = np.array([[[0.50, 0.10], [0.55, -0.05], [0.45, 0.0]], [[0.66, 0.0], [0.52, 0.12], [0.48, -0.1]]])
    env = TabletopEnv(["lift", "place"], impl="c", layouts=anchors, layout_jitter=0.02)
    s = _reset(env, n=16, seed=3)
    obs = np.asarray(s.obs)
    tid = np.arange(16) % 2
    xy = np.stack([obs[:, 4:6], obs[:, 7:9], obs[:, 10:12]], axis=1)  # cube_a, cube_b, target
    off = xy - anchors[tid]
    assert np.abs(off).max() <= 0.02 + 1e-5 and np.abs(off).max() > 0.005  # around the anchor, not on it
    free = np.asarray(_reset(TabletopEnv(["lift"], impl="c"), n=16, seed=3).obs)[:, 4:6]
    lo, hi = sim_tasks.get_task("lift").x_range, sim_tasks.get_task("lift").y_range
    assert (free[:, 0] >= lo[0]).all() and (free[:, 0] <= lo[1]).all() and (np.abs(free[:, 1]) <= hi[1]).all()
    with pytest.raises(ConfigError, match=r"need \(2, 3, 2\)"):
        TabletopEnv(["lift", "place"], impl="c", layouts=anchors[:1], layout_jitter=0.02)
    with pytest.raises(ConfigError, match="jitter > 0"):
        TabletopEnv(["lift", "place"], impl="c", layouts=anchors, layout_jitter=0.0)


def test_replaying_an_expert_demonstration_in_its_own_scene_succeeds():
    """The one-shot protocol's scene: with `layout_jitter` the evaluation starts at the demonstration's own layout
    (here within 0.1 mm), where replaying the expert's recorded actions repeats its successful episode; demonstrations
    without states cannot give a layout."""
    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from mint_jax.sim.demos import collect
    from tests.tiny import sim_policy

    (ep,), _ = collect(("lift",), 1, seed=11, progress=False, impl="c")
    cfg = EvalConfig(
        tasks=("lift",), num_envs=2, episodes_per_task=2, segment=60, actor="replay", impl="c", layout_jitter=1e-4
    )
    policy = sim_policy()
    res = Evaluator(policy, cfg, demos={"lift": {"action": ep.action, "state": ep.state}}).run(progress=False)
    assert res["tasks"]["lift"]["success_rate"] == 1.0, res["tasks"]
    with pytest.raises(ConfigError, match=r"demonstrations of \['lift'\] carry no states"):
        Evaluator(policy, cfg, demos={"lift": ep.action})
