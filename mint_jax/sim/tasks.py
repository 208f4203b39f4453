"""Tabletop tasks on the Panda scene: layouts, instructions, success, and scripted experts (all jittable).

Tasks (the default suite) and held-out variants:

    lift          "lift the red cube"                       cube_a above 10 cm
    place         "put the red cube on the blue target"     cube_a resting within 3 cm of the target
    push          "push the red cube to the blue target"    cube_a within 4 cm of the target (never grasped)
    stack         "stack the red cube on the green cube"    cube_a resting on cube_b (xy within 2 cm)
    *_far         lift / place / stack with layouts outside the training range (x 0.62-0.70 m)
    place_green, stack_green  new object/target combinations (the green cube is the object)
    lift_then_place  two tasks in sequence (extended horizon)

Every function takes the task *kind* as an index into KINDS that may be traced, so one jitted
program (`TaskTable` indexed by a per-environment task id) runs a whole suite.

State vector (`STATE_DIM` = 16, world frame, metres): grip site position (3), finger opening (1),
cube_a (3), cube_b (3), target (3), cube_a - grip (3).

Experts are phase machines: `expert_action(kind, state, phase, t_in_phase) -> (action, phase')`. A
phase label per step goes into the demonstrations. Every phase ends on something the state shows (a
position reached, the fingers closed or open; step counts only as rare timeouts), so the expert is a
function of what a state-conditioned policy sees and can be cloned.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.sim.control import MAX_DPOS
from mint_jax.sim.scene import CUBE_HALF

STATE_DIM = 16
HOVER = 0.10  # approach height above an object (grip site)
PHASE_TIMEOUT = 25  # control steps before a phase moves on even if its tolerance was not met
GRASP_CLOSED = 0.038  # finger opening (m) below which a grasp has closed (on a 4 cm cube it settles at 0.036)
RELEASE_OPEN = 0.072  # finger opening (m) above which a release is done (fully open: 0.080)
HOLD_TIMEOUT = 12  # control steps before a grasp / release moves on if the fingers never get there
GAIN = 1.0  # fraction of the remaining error commanded per step (clipped by the controller)
PHASES = ("approach", "descend", "grasp", "lift", "carry", "lower", "release", "retreat", "push")


KINDS = ("lift", "place", "push", "stack")
LIFT, PLACE, PUSH, STACK = range(len(KINDS))


@dataclasses.dataclass(frozen=True)
class Task:
    name: str
    instruction: str
    kind: str  # one of KINDS
    x_range: tuple[float, float] = (0.45, 0.60)
    y_range: tuple[float, float] = (-0.15, 0.15)
    horizon: int = 100  # control steps per episode (5 s at 20 Hz)
    swap_cubes: bool = False  # the green cube (cube_b) is the object, the red one the other

    @property
    def kind_id(self) -> int:
        return KINDS.index(self.kind)


TASKS = {
    t.name: t
    for t in (
        Task("lift", "lift the red cube", "lift", horizon=60),
        Task("place", "put the red cube on the blue target", "place", horizon=110),
        Task("push", "push the red cube to the blue target", "push", horizon=160),
        Task("stack", "stack the red cube on the green cube", "stack", horizon=110),
        Task("lift_far", "lift the red cube", "lift", x_range=(0.62, 0.70), horizon=60),
        Task("place_far", "put the red cube on the blue target", "place", x_range=(0.62, 0.70), horizon=110),
        Task("stack_far", "stack the red cube on the green cube", "stack", x_range=(0.62, 0.70), horizon=110),
        # new object/target combinations: the green cube is never the manipulated object in training
        Task("place_green", "put the green cube on the blue target", "place", swap_cubes=True, horizon=110),
        Task("stack_green", "stack the green cube on the red cube", "stack", swap_cubes=True, horizon=110),
        Task("lift_then_place", "lift the red cube, then put it on the blue target", "place", horizon=160),
    )
}
DEFAULT_SUITE = ("lift", "place", "push", "stack")


def get_task(name) -> Task:
    if isinstance(name, Task):
        return name
    if name not in TASKS:
        raise ConfigError(f"unknown task '{name}' (known: {', '.join(TASKS)})")
    return TASKS[name]


class TaskTable(NamedTuple):
    """Per-task parameters as arrays, indexed by a (traced) task id: one compiled program serves every
    task of a suite."""

    kind: jax.Array  # (T,) int32 index into KINDS
    lo: jax.Array  # (T, 2) layout lower corner (x, y)
    hi: jax.Array  # (T, 2)
    horizon: jax.Array  # (T,) int32
    swap: jax.Array  # (T,) bool: the task manipulates cube_b
    anchor: jax.Array  # (T, 3, 2) a fixed layout (cube_a, cube_b, target xy) where `jitter` > 0
    jitter: jax.Array  # (T,) float32 0: layouts drawn from [lo, hi]; > 0: each object within +- jitter of `anchor`

    @staticmethod
    def of(tasks, anchors=None, jitter: float = 0.0) -> TaskTable:
        """`anchors` (T, 3, 2): every episode of task i starts at layout anchors[i] with each object moved by up to
        +- `jitter` (m) in x and y, as LIBERO's init states vary around one scene; None: the tasks' ranges."""
        ts = [get_task(t) for t in tasks]
        if not ts:
            raise ConfigError("no tasks given")
        if anchors is not None and (np.shape(anchors) != (len(ts), 3, 2) or not jitter > 0):
            raise ConfigError(
                f"layout anchors of shape {np.shape(anchors)} with jitter {jitter}: need ({len(ts)}, 3, 2) "
                "(cube_a, cube_b, target xy per task) and jitter > 0"
            )
        return TaskTable(
            kind=jnp.array([t.kind_id for t in ts], jnp.int32),
            lo=jnp.array([[t.x_range[0], t.y_range[0]] for t in ts], jnp.float32),
            hi=jnp.array([[t.x_range[1], t.y_range[1]] for t in ts], jnp.float32),
            horizon=jnp.array([t.horizon for t in ts], jnp.int32),
            swap=jnp.array([t.swap_cubes for t in ts], bool),
            anchor=jnp.zeros((len(ts), 3, 2), jnp.float32) if anchors is None else jnp.asarray(anchors, jnp.float32),
            jitter=jnp.full((len(ts),), 0.0 if anchors is None else jitter, jnp.float32),
        )


def sample_layout(lo, hi, rng, anchor=None, jitter=0.0):
    """(cube_a xy, cube_b xy, target xy) uniform in the box [lo, hi]: objects at least 12 cm apart. With `jitter` > 0
    (may be traced): `anchor` (3, 2) with each object moved uniformly by up to +- jitter instead."""
    k1, k2 = jax.random.split(rng)
    cand = jax.random.uniform(k1, (8, 3, 2), minval=lo, maxval=hi)
    d = lambda a, b: jnp.linalg.norm(cand[:, a] - cand[:, b], axis=-1)  # noqa: E731
    ok = (d(0, 1) > 0.12) & (d(0, 2) > 0.12) & (d(1, 2) > 0.08)
    i = jnp.argmax(ok)  # the first good candidate (candidate 0 if none: rare, still a valid scene)
    xy = cand[i]
    if anchor is not None:
        near = anchor + jax.random.uniform(k2, (3, 2), minval=-1.0, maxval=1.0) * jitter
        xy = jnp.where(jitter > 0, near, xy)
    return xy[0], xy[1], xy[2]


# ------------------------------------------------------------------------------ state pieces
def unpack(state, swap=False):
    """Named pieces of the state; with `swap` 'a' is the task's object (cube_b) and 'b' the other."""
    a, b = state[4:7], state[7:10]
    a, b = jnp.where(swap, b, a), jnp.where(swap, a, b)
    return {"grip": state[0:3], "open": state[3], "a": a, "b": b, "target": state[10:13]}


def success(kind, state, swap=False):
    """Success of a task of kind `kind` (int index into KINDS, may be traced) in state (16,)."""
    s = unpack(state, swap)
    a, b, t = s["a"], s["b"], s["target"]
    resting = a[2] < CUBE_HALF + 0.01
    lift = a[2] > 0.10
    place = (jnp.linalg.norm(a[:2] - t[:2]) < 0.03) & resting & (s["grip"][2] > a[2] + 0.03)
    push = jnp.linalg.norm(a[:2] - t[:2]) < 0.04
    on_top = (jnp.abs(a[2] - (b[2] + 2 * CUBE_HALF)) < 0.012) & (jnp.linalg.norm(a[:2] - b[:2]) < 0.02)
    stack = on_top & (s["open"] > 0.05)
    return jnp.stack([lift, place, push, stack])[kind]


# ------------------------------------------------------------------------------ experts
def _toward(grip, goal, gripper):
    # clipped as the controller clips, so a demonstration's action is exactly what was executed
    d = jnp.clip((goal - grip) * GAIN, -MAX_DPOS, MAX_DPOS)
    return jnp.concatenate([d, jnp.zeros(3), jnp.asarray(gripper, jnp.float32)[None]]), jnp.linalg.norm(goal - grip)


def _push_expert(s, phase, t):
    grip, a = s["grip"], s["a"]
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


def _pick_expert(kind, s, phase, t):
    grip, a = s["grip"], s["a"]
    place_at = jnp.where(
        kind == STACK,
        s["b"] + jnp.array([0, 0, 2 * CUBE_HALF + 0.005]),
        s["target"] + jnp.array([0, 0, CUBE_HALF + 0.005]),
    )
    up = jnp.array([0, 0, HOVER])
    # phase: 0 approach, 1 descend, 2 grasp, 3 lift, 4 carry, 5 lower, 6 release, 7 retreat
    lifted = jnp.concatenate([a[:2], jnp.array([0.20])])
    goals = jnp.stack([a + up, a, a, lifted, place_at + up, place_at, place_at, place_at + up])
    grippers = jnp.array([1, 1, 0, 0, 0, 0, 1, 1], jnp.float32)
    p = jnp.clip(phase, 0, 7)
    act, err = _toward(grip, goals[p], grippers[p])
    last = jnp.where(kind == LIFT, 3, 7)
    tol = jnp.where(p == 1, 0.008, 0.015)
    # grasp / release end on what the state shows (the fingers closed on the cube / open again), not on
    # a step count: a policy that sees only the state cannot tell how long a hold has lasted, so a timed
    # hold teaches it to wait without end (it plans "hold k more steps" anew at every step)
    fingers_done = jnp.where(p == 2, s["open"] < GRASP_CLOSED, s["open"] > RELEASE_OPEN)
    wait = (p == 2) | (p == 6)
    done_here = jnp.where(wait, fingers_done | (t >= HOLD_TIMEOUT), (err < tol) | (t >= PHASE_TIMEOUT))
    nxt = jnp.where((p < last) & done_here, phase + 1, phase)
    return act, nxt, p  # the phase is its own label (PHASES[0:8])


def expert_action(kind, state, phase, t, swap=False):
    """-> (action (7,), next phase, phase label id) for a task of kind `kind` (may be traced).
    Pick-and-place style for lift/place/stack; push approaches from behind the cube, closed, and pushes
    along the cube->target line."""
    s = unpack(state, swap)
    push = _push_expert(s, phase, t)
    pick = _pick_expert(kind, s, phase, t)
    return jax.tree.map(lambda x, y: jnp.where(kind == PUSH, x, y), push, pick)
