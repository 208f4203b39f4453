"""One LIBERO task as the MJX backend reads it: the bundle `eval/clients/libero_export.py` writes from the reference.

    task = LiberoTask.load("runs/libero_mjx/libero_spatial/task0")
    task.model            # mujoco.MjModel of the scene robosuite compiled (loaded by this environment's MuJoCo)
    task.init_states      # (trials, 1 + nq + nv): the benchmark's fixed init states
    task.osc, task.gripper   # the controller's and the gripper's parameters (`osc.py`)
    task.reference()      # the reference rollout (reference.npz), when exported with --reference-steps
    write_portable(task, OUT)   # the same bundle for another machine: the model as an .mjb without textures

The arm's mass-matrix block is read from MJX-Warp's sparse inertia (`mass_index`: which entry of MuJoCo's sparse
`M` each (i, j) of the arm's block is, found once from MuJoCo C's own `mj_fullM`); `mjx.full_m` does not take
Warp data (mujoco-mjx 4.2).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import lzma
import pathlib
import re
import shutil
import tempfile

import mujoco
import numpy as np

from mint_jax.sim.libero.osc import GripperParams, OSCParams

FILES = ("init_states.npy", "meta.json")
SCENES = ("scene.xml", "scene.mjb.xz")  # the reference's XML (assets by absolute path) or `write_portable`'s binary


def _load_model(d: pathlib.Path) -> mujoco.MjModel:
    if (d / "scene.xml").exists():
        try:
            return mujoco.MjModel.from_xml_path(str(d / "scene.xml"))
        except ValueError as e:
            raise ValueError(f"{d / 'scene.xml'}: MuJoCo {mujoco.__version__} cannot load it: {e}") from None
    with tempfile.NamedTemporaryFile(suffix=".mjb") as f:
        f.write(lzma.decompress((d / "scene.mjb.xz").read_bytes()))
        f.flush()
        return mujoco.MjModel.from_binary_path(f.name)


def write_portable(task: LiberoTask, out) -> pathlib.Path:
    """The bundle without its absolute asset paths, for another machine: the compiled model as MuJoCo's binary
    (`scene.mjb.xz`, meshes inside) with the texture images left out (the physics is the same: `model_digest`),
    and the other files as they are. libero_spatial task 0: 23 MB (its assets: 77 MB)."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    xml = (task.dir / "scene.xml").read_text()
    xml = re.sub(r"<texture[^>]*\sfile=\"[^\"]*\"[^>]*/>", "", xml)
    xml = re.sub(r'\stexture="[^"]*"', "", xml)
    model = mujoco.MjModel.from_xml_string(xml)
    if model_digest(model) != model_digest(task.model):
        raise ValueError(f"{task.dir}: the scene without textures differs in its physics; not written")
    with tempfile.NamedTemporaryFile(suffix=".mjb") as f:
        mujoco.mj_saveModel(model, f.name, None)
        (out / "scene.mjb.xz").write_bytes(lzma.compress(pathlib.Path(f.name).read_bytes(), preset=6))
    for name in (*FILES, "reference.npz"):
        if (task.dir / name).exists():
            shutil.copy2(task.dir / name, out / name)
    return out


def model_digest(m: mujoco.MjModel) -> str:
    """A digest of what the physics reads: bodies, joints, geoms, meshes, actuators, options."""
    h = hashlib.sha256()
    for f in ("body_mass", "body_inertia", "body_pos", "body_quat", "jnt_type", "jnt_range", "dof_damping",
              "dof_armature", "geom_type", "geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_contype",
              "geom_conaffinity", "mesh_vert", "mesh_face", "actuator_gainprm", "actuator_biasprm",
              "actuator_ctrlrange", "qpos0"):  # fmt: skip
        h.update(np.ascontiguousarray(getattr(m, f)).tobytes())
    h.update(str((m.opt.timestep, m.opt.integrator, m.opt.cone, m.opt.solver, m.opt.iterations)).encode())
    return h.hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class LiberoTask:
    dir: pathlib.Path
    meta: dict
    model: mujoco.MjModel
    init_states: np.ndarray

    @classmethod
    def load(cls, path) -> LiberoTask:
        d = pathlib.Path(path)
        missing = [f for f in FILES if not (d / f).exists()]
        if not any((d / f).exists() for f in SCENES):
            missing.insert(0, " or ".join(SCENES))
        if missing:
            raise FileNotFoundError(
                f"{d}: not a LIBERO task bundle (missing {', '.join(missing)}); write one with "
                "`mint_jax/eval/clients/libero_export.py` in .venv-libero"
            )
        meta = json.loads((d / "meta.json").read_text())
        model = _load_model(d)
        init = np.load(d / "init_states.npy")
        want = 1 + model.nq + model.nv
        if init.ndim != 2 or init.shape[1] != want:
            raise ValueError(f"{d / 'init_states.npy'}: shape {init.shape}, want (trials, {want}) = 1 + nq + nv")
        if (model.nq, model.nv, model.nu) != (meta["nq"], meta["nv"], meta["nu"]):
            raise ValueError(
                f"{d}: the scene loads with nq / nv / nu {model.nq} / {model.nv} / {model.nu}, the reference had "
                f"{meta['nq']} / {meta['nv']} / {meta['nu']}"
            )
        return cls(d, meta, model, init)

    @property
    def name(self) -> str:
        return self.meta["task"]

    @property
    def instruction(self) -> str:
        return self.meta["instruction"]

    @functools.cached_property
    def osc(self) -> OSCParams:
        return OSCParams.from_meta(self.meta["controller"])

    @functools.cached_property
    def gripper(self) -> GripperParams:
        return GripperParams.from_meta(self.meta["gripper"])

    @property
    def substeps(self) -> int:
        dt = float(self.model.opt.timestep)
        if abs(dt - self.meta["model_timestep"]) > 1e-12:
            raise ValueError(f"{self.dir}: scene timestep {dt} != the reference's {self.meta['model_timestep']}")
        return int(self.meta["substeps"])

    def id(self, kind: str, name: str) -> int:
        obj = {"site": mujoco.mjtObj.mjOBJ_SITE, "body": mujoco.mjtObj.mjOBJ_BODY}[kind]
        i = mujoco.mj_name2id(self.model, obj, name)
        if i < 0:
            raise ValueError(f"{self.dir / 'scene.xml'}: no {kind} named {name!r}")
        return i

    @functools.cached_property
    def mass_index(self) -> np.ndarray:
        """(7, 7) int: 1 + the index into MuJoCo's sparse M of each entry of the arm's block (0: a structural
        zero)."""
        d = mujoco.MjData(self.model)
        d.M[:] = np.arange(1, d.M.shape[0] + 1, dtype=np.float64)
        dense = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, d, dense)
        idx = np.asarray(self.meta["controller"]["qvel_index"])
        return np.rint(dense[np.ix_(idx, idx)]).astype(np.int32)

    def reference(self) -> dict:
        path = self.dir / "reference.npz"
        if not path.exists():
            raise FileNotFoundError(f"{path}: export the task with --reference-steps N for a reference rollout")
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
