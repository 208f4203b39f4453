"""Run in .venv-libero by tests/test_libero.py: `python tests/libero_worker.py CLIENT_PY INTENTS_NPZ`; prints one
JSON object.

Imports our LIBERO client (mint_jax/eval/clients/libero_client.py) by path and checks, against independent
implementations, what it computes:
- conversions: its quaternion -> axis-angle against robosuite's `quat2axisangle` (the training data's) and
  scipy's rotations; its 180-degree turn against np.rot90;
- on libero_spatial task 0 (one env): its state against the simulator's own data (the eef site position, the
  eef body's quaternion through scipy, the finger joints' qpos); the gripper command's sign (closing shrinks the
  finger gap, opening widens it);
- its episode loop with the benchmark's goal check: from the init state a no-op policy does not succeed; after
  the goal's object is moved by hand (its free joint's qpos) onto the goal's target, the same loop reports success;
- intent injection: the intent file `mint eval libero` wrote (INTENTS_NPZ) as the client reads it, the task's
  instruction found in it, and what its episode loop sends: step t's tokens, held at the demo's last step.
Also the seconds the env takes to create, reset and step (no policy).
"""

import importlib.util
import json
import sys
import time

import numpy as np
from libero.libero import benchmark
from robosuite.utils import transform_utils
from scipy.spatial.transform import Rotation


def load_client(path: str):
    spec = importlib.util.spec_from_file_location("libero_client", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def conversions(client) -> dict:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # identity (both signs), 180 degrees about x, 90 about y, and a rotation too small for float64's acos
    special = np.asarray([[0, 0, 0, 1], [0, 0, 0, -1], [1, 0, 0, 0], [0, 0.7071068, 0, 0.7071068], [1e-9, 0, 0, 1]])
    ours, special_ours = ([client.quat_to_axis_angle(x) for x in qs] for qs in (q, special))
    ours = np.stack(ours)
    robosuite = np.stack([transform_utils.quat2axisangle(x.copy()) for x in np.concatenate([q, special])])
    same_rotation = Rotation.from_rotvec(ours).as_matrix() - Rotation.from_quat(q).as_matrix()
    w_pos = q[:, 3] >= 0  # where scipy's canonical rotation vector (angle <= pi) is robosuite's too
    image = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    return {
        "quats": len(q) + len(special),
        "max_diff_robosuite": float(np.abs(np.concatenate([ours, np.stack(special_ours)]) - robosuite).max()),
        "max_diff_rotation_matrix": float(np.abs(same_rotation).max()),
        "max_diff_scipy_rotvec_w_nonneg": float(np.abs(ours[w_pos] - Rotation.from_quat(q[w_pos]).as_rotvec()).max()),
        "special": [x.tolist() for x in special_ours],
        "rotate_180_is_rot90_twice": bool(np.array_equal(client.rotate_180(image), np.rot90(image, 2))),
        "rotate_180_contiguous": bool(client.rotate_180(image).flags["C_CONTIGUOUS"]),
    }


def state_checks(client, env, obs) -> dict:
    sim, robot = env.env.sim, env.env.robots[0]
    state = client.state_of(obs)
    site_pos = sim.data.site_xpos[robot.eef_site_id]
    body_wxyz = sim.data.body_xquat[sim.model.body_name2id(robot.robot_model.eef_name)]
    eef = Rotation.from_quat(body_wxyz, scalar_first=True)
    fingers = sim.data.qpos[robot._ref_gripper_joint_pos_indexes]
    return {
        "state_shape": list(state.shape),
        "max_diff_eef_pos": float(np.abs(state[:3] - site_pos).max()),
        "max_diff_eef_rotation": float(np.abs(Rotation.from_rotvec(state[3:6]).as_matrix() - eef.as_matrix()).max()),
        "max_diff_gripper_qpos": float(np.abs(state[6:] - fingers).max()),
    }


def gripper_checks(client, env, obs) -> dict:
    def gap(o):
        q = o["robot0_gripper_qpos"]
        return float(q[0] - q[1])

    out = {"gripper_open_action": client.GRIPPER_OPEN, "gap_start": gap(obs)}
    for name, command in (("closed", -client.GRIPPER_OPEN), ("opened", client.GRIPPER_OPEN)):
        for _ in range(10):
            obs, _, _, _ = env.step([0.0] * 6 + [command])
        out[f"gap_{name}"] = gap(obs)
    return out


class NoOp:
    """A policy that never moves: every action is the client's no-op."""

    def infer(self, request):
        return {"actions": np.asarray(NOOP)}


def move_onto_target(env) -> list:
    """Put the goal's object 4 cm above its target (the free joint's qpos; velocities zeroed), for ("on", a, b)."""
    goal = [tuple(s) for s in env.env.parsed_problem["goal_state"]]
    (pred, obj, target), *_ = goal
    assert pred.lower() == "on" and len(goal) == 1, goal
    sim = env.env.sim
    joint = env.env.objects_dict[obj].joints[-1]
    start, _ = sim.model.get_joint_qpos_addr(joint)
    vel, _ = sim.model.get_joint_qvel_addr(joint)
    sim.data.qpos[start : start + 3] = sim.data.body_xpos[env.env.obj_body_id[target]] + [0.0, 0.0, 0.04]
    sim.data.qvel[vel : vel + 6] = 0.0
    sim.forward()
    return [pred, obj, target]


def goal_checks(client, env, task, init_state, spec) -> dict:
    obs = client.settle(env, client.start(env, init_state))
    before = client.run_episode(env, NoOp(), obs, task.language, spec, max_steps=5)
    obs = client.start(env, init_state)
    goal = move_onto_target(env)
    obs = client.settle(env, env.env._get_observations(force_update=True))
    after = client.run_episode(env, NoOp(), obs, task.language, spec, max_steps=5)
    return {"goal": goal, "before": before, "after": after, "check_success_after": bool(env.check_success())}


class Recorder:
    """Records each request's injected tokens; replies with the no-op and the server's "injected" flag."""

    def __init__(self):
        self.sent = []

    def infer(self, request):
        tokens = request.get("inject_tokens")
        self.sent.append(None if tokens is None else np.asarray(tokens).tolist())
        return {"actions": np.asarray(NOOP), "mint": {"injected": tokens is not None}}


def injection_checks(client, env, task, init_state, spec, path) -> dict:
    intents = client.load_intents(path)
    out = {"file": {k: v.tolist() for k, v in intents.items()}}
    mine = client.task_intents(intents, task.language.upper() + ".", path)  # matched whatever the case / period
    obs = client.settle(env, client.start(env, init_state), steps=1)
    rec = Recorder()
    out["episode"] = client.run_episode(env, rec, obs, task.language, spec, max_steps=5, intents=mine)
    out["sent"] = rec.sent
    try:
        client.task_intents(intents, "stack the towers of hanoi", path)
    except ValueError as e:
        out["missing"] = str(e)
    return out


def main() -> None:
    global NOOP
    client = load_client(sys.argv[1])
    NOOP = client.NOOP
    out = {"conversions": conversions(client)}
    suite = benchmark.get_benchmark_dict()["libero_spatial"]()
    task, init_states = suite.get_task(0), suite.get_task_init_states(0)
    t0 = time.perf_counter()
    env = client.make_env(task, seed=7)
    out["env_create_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    obs = client.start(env, init_states[0])
    out["reset_s"] = time.perf_counter() - t0  # robosuite's hard reset (the protocol's)
    env.env.hard_reset = False  # the checks below do not depend on re-loading the model: 13 s less per reset
    t0 = time.perf_counter()
    obs = client.settle(env, obs)
    out["env_step_s"] = (time.perf_counter() - t0) / client.WAIT_STEPS
    out["state"] = state_checks(client, env, obs)
    out["gripper"] = gripper_checks(client, env, obs)
    spec = {"keys": [client.PRIMARY, client.WRIST, client.STATE, client.PROMPT], "image_size": (64, 64)}
    out["goal"] = goal_checks(client, env, task, init_states[0], {**spec, "replan_every": 1})
    out["injection"] = injection_checks(client, env, task, init_states[0], {**spec, "replan_every": 1}, sys.argv[2])
    out["init_states"] = [int(x) for x in init_states.shape]
    env.close()
    client.EVENTS.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
