"""Tabletop tasks on the Panda scene: layouts, instructions, success, and scripted experts (all jittable).

Tasks (the default suite) and held-out variants:

    lift          "lift the red cube"                       cube_a above 10 cm
    place         "put the red cube on the blue target"     cube_a resting within 3 cm of the target
    push          "push the red cube to the blue target"    cube_a within 4 cm of the target (never grasped)
    stack         "stack the red cube on the green cube"    cube_a resting on cube_b (xy within 2 cm)
    *_far         the same with layouts outside the training range (x 0.62-0.70 m)
    lift_then_place  two tasks in sequence (extended horizon)

State vector (`STATE_DIM` = 16, world frame, metres): grip site position (3), finger opening (1),
cube_a (3), cube_b (3), target (3), cube_a - grip (3).

Experts are phase machines: `expert_action(task, state, phase, t_in_phase) -> (action, phase')`. A
phase label per step goes into the demonstrations.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.sim.scene import CUBE_HALF

STATE_DIM = 16
HOVER = 0.10         # approach height above an object (grip site)
PHASE_TIMEOUT = 25   # control steps before a phase moves on even if its tolerance was not met
GAIN = 1.0           # fraction of the remaining error commanded per step (clipped by the controller)
PHASES = ("approach", "descend", "grasp", "lift", "carry", "lower", "release", "retreat", "push")


@dataclasses.dataclass(frozen=True)
class Task:
    name: str
    instruction: str
    kind: str                 # lift | place | push | stack | lift_then_place
    x_range: tuple[float, float] = (0.45, 0.60)
    y_range: tuple[float, float] = (-0.15, 0.15)
    horizon: int = 100        # control steps per episode (5 s at 20 Hz)


TASKS = {t.name: t for t in (
    Task("lift", "lift the red cube", "lift", horizon=60),
    Task("place", "put the red cube on the blue target", "place", horizon=110),
    Task("push", "push the red cube to the blue target", "push", horizon=160),
    Task("stack", "stack the red cube on the green cube", "stack", horizon=110),
    Task("lift_far", "lift the red cube", "lift", x_range=(0.62, 0.70), horizon=60),
    Task("place_far", "put the red cube on the blue target", "place", x_range=(0.62, 0.70), horizon=110),
    Task("lift_then_place", "lift the red cube, then put it on the blue target", "place", horizon=160),
)}
DEFAULT_SUITE = ("lift", "place", "push", "stack")


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ConfigError(f"unknown task '{name}' (known: {', '.join(TASKS)})")
    return TASKS[name]


def sample_layout(task: Task, rng):
    """(cube_a xy, cube_b xy, target xy): objects at least 12 cm apart."""
    k1, k2 = jax.random.split(rng)
    lo = jnp.array([task.x_range[0], task.y_range[0]])
    hi = jnp.array([task.x_range[1], task.y_range[1]])
    cand = jax.random.uniform(k1, (8, 3, 2), minval=lo, maxval=hi)
    d = lambda a, b: jnp.linalg.norm(cand[:, a] - cand[:, b], axis=-1)  # noqa: E731
    ok = (d(0, 1) > 0.12) & (d(0, 2) > 0.12) & (d(1, 2) > 0.08)
    i = jnp.argmax(ok)  # the first good candidate (candidate 0 if none: rare, still a valid scene)
    return cand[i, 0], cand[i, 1], cand[i, 2]


# ------------------------------------------------------------------------------ state pieces
def unpack(state):
    return {"grip": state[0:3], "open": state[3], "a": state[4:7], "b": state[7:10], "target": state[10:13]}


def success(task: Task, state):
    s = unpack(state)
    a, b, t = s["a"], s["b"], s["target"]
    resting = a[2] < CUBE_HALF + 0.01
    if task.kind == "lift":
        return a[2] > 0.10
    if task.kind == "place":
        return (jnp.linalg.norm(a[:2] - t[:2]) < 0.03) & resting & (s["grip"][2] > a[2] + 0.03)
    if task.kind == "push":
        return jnp.linalg.norm(a[:2] - t[:2]) < 0.04
    if task.kind == "stack":
        on_top = (jnp.abs(a[2] - (b[2] + 2 * CUBE_HALF)) < 0.012) & (jnp.linalg.norm(a[:2] - b[:2]) < 0.02)
        return on_top & (s["open"] > 0.05)
    raise ConfigError(f"unknown task kind {task.kind}")


# ------------------------------------------------------------------------------ experts
def _toward(grip, goal, gripper):
    d = (goal - grip) * GAIN
    return jnp.concatenate([d, jnp.zeros(3), jnp.asarray(gripper, jnp.float32)[None]]), jnp.linalg.norm(goal - grip)


def expert_action(task: Task, state, phase, t):
    """-> (action (7,), next phase, phase label id). Pick-and-place style for lift/place/stack; push
    approaches from behind the cube, closed, and pushes along the cube->target line."""
    s = unpack(state)
    grip, a = s["grip"], s["a"]
    if task.kind == "push":
        u = s["target"][:2] - a[:2]
        u = u / jnp.maximum(jnp.linalg.norm(u), 1e-6)
        behind = jnp.concatenate([a[:2] - u * 0.065, jnp.array([CUBE_HALF])])
        # closed loop: stay on the cube->target line just behind the cube and advance along it, so a
        # cube that slides sideways is steered back
        dist = jnp.linalg.norm(s["target"][:2] - a[:2])
        rel = a[:2] - grip[:2]
        lateral = rel - jnp.dot(rel, u) * u  # off the push line: steer back onto it
        goal_push = jnp.concatenate([grip[:2] + u * jnp.minimum(dist, 0.01) + 0.5 * lateral, jnp.array([CUBE_HALF])])
        retreat = jnp.concatenate([grip[:2] - u * 0.02, jnp.array([HOVER])])
        goals = jnp.stack([behind + jnp.array([0, 0, HOVER]), behind, goal_push, retreat])
        g = jnp.clip(phase, 0, 3)
        act, err = _toward(grip, goals[g], 0.0)
        advance = jnp.where(g < 2, (err < 0.012) | (t >= PHASE_TIMEOUT), jnp.where(g == 2, dist < 0.02, False))
        lost = (g == 2) & (jnp.linalg.norm(rel) > 0.07)  # the cube slid off the fingers: approach again
        nxt = jnp.where(lost, 0, jnp.where(advance, phase + 1, phase))
        label = jnp.array([0, 1, 8, 7])[g]
        return act, nxt, label
    place_at = jnp.where(task.kind == "stack", s["b"] + jnp.array([0, 0, 2 * CUBE_HALF + 0.005]),
                         s["target"] + jnp.array([0, 0, CUBE_HALF + 0.005]))
    up = jnp.array([0, 0, HOVER])
    # phase: 0 approach, 1 descend, 2 grasp, 3 lift, 4 carry, 5 lower, 6 release, 7 retreat
    lifted = jnp.concatenate([a[:2], jnp.array([0.20])])
    goals = jnp.stack([a + up, a, a, lifted, place_at + up, place_at, place_at, place_at + up])
    grippers = jnp.array([1, 1, 0, 0, 0, 0, 1, 1], jnp.float32)
    p = jnp.clip(phase, 0, 7)
    act, err = _toward(grip, goals[p], grippers[p])
    last = 3 if task.kind == "lift" else 7
    tol = jnp.where(p == 1, 0.008, 0.015)
    wait = (p == 2) | (p == 6)
    done_here = jnp.where(wait, t >= 6, (err < tol) | (t >= PHASE_TIMEOUT))
    nxt = jnp.where((p < last) & done_here, phase + 1, phase)
    return act, nxt, p  # the phase is its own label (PHASES[0:8])
