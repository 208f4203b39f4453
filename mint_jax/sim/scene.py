"""The MJX manipulation scene: menagerie's Panda on a table with two cubes and a visual target.

Built with `mujoco.MjSpec` from the packaged `panda.xml` (`sim/assets.py`), following MuJoCo
Playground's PandaPickCube recipe for MJX: only primitive geoms collide (a hand capsule, the fingertip
pad boxes, the cubes, the floor/table plane); every mesh geom of the arm is visual only. Physics:
timestep 0.005 s, 5 solver iterations, 8 line-search iterations, implicitfast, Euler damping off;
`build_model(max_contact_points=12)` adds the recipe's contact cap (off by default, see below).

Names the tasks rely on:
    site  'grip'       between the fingertips (the end effector the controller moves)
    bodies 'cube_a', 'cube_b'  free 4 cm cubes (red, green); 'target' a mocap body (visual disc)
    actuators 'actuator1'..'actuator7' (arm joint position servos), 'actuator8' (gripper, 0..255)
"""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from mint_jax.sim.assets import panda_dir

CUBE_HALF = 0.02
HOME_QPOS = np.array([0.0, 0.3, 0.0, -1.9, 0.0, 2.2, 0.785, 0.04, 0.04])  # hand above the table, pointing down
ARM_JOINTS = 7
# MJX collision caps (-1 = none), see `build_model`. The scene can emit 32 contacts (138 constraint rows);
# `max_contact_points` 12 (MuJoCo Playground's Panda recipe) leaves 58 rows; MJX stepped 1.07-1.9x faster on the
# 2-core CPU (N = 16, three noisy measurements), every expert still solving its task (64 / 64; at 8 stack fails 7
# of 16). Off by default: the quickstart on the capped scene reached 62.5% against 71.9% (one run each, 2026-12-20,
# before the controller's gravity feed-forward and the state-ended holds; not re-measured since)
MAX_CONTACT_POINTS = -1
MAX_GEOM_PAIRS = -1
# The gripper servo's stiffness (gain and bias of menagerie's 'actuator8', same mapping of 0..255 to the opening) x
# GRIP_STIFFNESS: about 3 x 4 N of squeeze on a 4 cm cube instead of 4 N (a real Panda hand squeezes 70 N). With
# menagerie's value a cube slid ~2.5 cm down the fingerpads while the expert lifted it in MuJoCo C (and MuJoCo Warp,
# which matches C): MJX-JAX's box-box collisions emit more contacts (6-10 against 2-4) and held it. MuJoCo C
# expert success, 48 episodes per task (2026-12-24): stack 30 / 48 and place 40 / 48 at x 1, 45 and 48 at x 3.
GRIP_STIFFNESS = 3.0


@functools.lru_cache(maxsize=4)
def build_model(max_contact_points: int = MAX_CONTACT_POINTS, max_geom_pairs: int = MAX_GEOM_PAIRS) -> mujoco.MjModel:
    spec = mujoco.MjSpec.from_file(str(panda_dir() / "panda.xml"))
    # MJX-only caps (MuJoCo C ignores them): keep the `max_contact_points` most penetrating contacts, and
    # run each collision function on its `max_geom_pairs` nearest pairs only (-1: no cap)
    if max_contact_points > -1:
        spec.add_numeric(name="max_contact_points", data=[max_contact_points])
    if max_geom_pairs > -1:
        spec.add_numeric(name="max_geom_pairs", data=[max_geom_pairs])
    spec.option.timestep = 0.005
    spec.option.iterations = 5
    spec.option.ls_iterations = 8
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    grip = spec.actuator("actuator8")
    grip.gainprm[0] *= GRIP_STIFFNESS
    grip.biasprm[1] *= GRIP_STIFFNESS
    grip.biasprm[2] *= GRIP_STIFFNESS
    # collisions: primitives only (MJX); the arm's collision meshes become visual
    for g in spec.geoms:
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            g.contype, g.conaffinity = 0, 0
    hand = spec.body("hand")
    # contact bits: robot (contype 2, conaffinity 0) touches objects only; objects (1, 3) touch the
    # robot, each other and the table (1, 1); robot-robot and robot-table pairs are never generated
    hand.add_geom(
        name="hand_capsule",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[0.04, 0.06, 0],
        fromto=[0, -0.06, 0.025, 0, 0.06, 0.025],
        contype=2,
        conaffinity=0,
        rgba=[0, 0, 0, 0],
    )
    hand.add_site(name="grip", pos=[0, 0, 0.1034], size=[0.005, 0, 0], rgba=[1, 0, 1, 0.5])
    for name in ("left_finger", "right_finger"):
        boxes = [g for g in spec.body(name).geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX]
        for i, g in enumerate(boxes):  # the main fingertip pad collides; the four small ones do not
            g.contype, g.conaffinity = (2, 0) if i == 0 else (0, 0)
            g.friction = [1.5, 0.01, 0.0001]
            g.condim = 3
    world = spec.worldbody
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.55, 0.5, 0.45],
        rgb2=[0.45, 0.4, 0.35],
        width=256,
        height=256,
    )
    spec.add_material(name="table", textures=["", "grid"], texrepeat=[8, 8])
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.5, 1.5, 0.05],
        material="table",
        contype=1,
        conaffinity=1,
    )
    world.add_light(name="key", pos=[0.6, -0.6, 1.8], dir=[-0.3, 0.3, -1], diffuse=[0.7, 0.7, 0.7])
    for name, rgba, pos in (("cube_a", [0.85, 0.15, 0.15, 1], [0.5, 0.0]), ("cube_b", [0.15, 0.7, 0.2, 1], [0.5, 0.2])):
        b = world.add_body(name=name, pos=[pos[0], pos[1], CUBE_HALF])
        b.add_freejoint(name=f"{name}_joint")
        b.add_geom(
            name=f"{name}_geom",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[CUBE_HALF] * 3,
            rgba=rgba,
            mass=0.05,
            friction=[1.0, 0.01, 0.0001],
            condim=3,
            contype=1,
            conaffinity=3,
        )
    t = world.add_body(name="target", mocap=True, pos=[0.6, -0.2, 0.0])
    t.add_geom(
        name="target_disc",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.035, 0.001, 0],
        contype=0,
        conaffinity=0,
        rgba=[0.2, 0.4, 1.0, 0.6],
    )
    world.add_camera(name="front", pos=[1.05, 0.0, 0.55], xyaxes=[0, 1, 0, -0.67, 0, 0.74])
    # wrist camera on the hand, behind the fingers, looking along them (the hand's +z)
    hand.add_camera(name="wrist", pos=[0.08, 0.0, 0.02], xyaxes=[0, 1, 0, 1, 0, 0], fovy=75)
    return spec.compile()


def home_qpos(m: mujoco.MjModel) -> np.ndarray:
    """Full qpos at home: the arm posture, fingers open, cubes at their default spots."""
    q = m.qpos0.copy()
    q[: len(HOME_QPOS)] = HOME_QPOS
    return q
