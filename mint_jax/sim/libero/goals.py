"""A LIBERO task's goal (its BDDL `:goal`, all predicates must hold) as a jitted function of batched MJX-Warp data.

    check = GoalCheck(task)
    done = check(state.data)          # (N,) bool, from the poses and contacts the data holds

Written from LIBERO's own predicates (`envs/predicates/base_predicates.py`, `envs/object_states/
base_object_states.py`) and robosuite's `check_contact`:

- `(On A B)`, B an object: B.check_ontop(A) = B's body z <= A's body z, a contact between any of B's and A's
  contact geoms (robosuite's list of contacts, margins included), and |A - B| in x, y < 0.03 m.

The other predicates LIBERO's suites use (`In` a region or container, `Open`, `Close`, `TurnOn`, `TurnOff`, and
`On` a region) are not implemented yet: such a task is refused by name, for the reference backend (`mint eval
libero`). Contacts: Warp keeps every world's contacts in one buffer (`contact__geom`, `contact__worldid`, the first
`nacon` valid), so the check runs on the batched data, not inside a vmap.
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from mint_jax.sim.libero.task import LiberoTask

ON_XY = 0.03  # LIBERO's check_ontop: the two bodies' x, y within this distance


class GoalCheck:
    def __init__(self, task: LiberoTask):
        self.task = task
        objects = {**task.meta.get("fixtures", {}), **task.meta["objects"]}
        goal = [[str(x) for x in g] for g in task.meta["goal"]]
        names: list[str] = []
        self.preds = []
        for g in goal:
            kind = g[0].lower()
            if kind != "on" or len(g) != 3 or any(x not in objects for x in g[1:]):
                raise NotImplementedError(
                    f"task {task.name}: goal predicate {tuple(g)} is not implemented in the MJX backend (it checks "
                    "(On OBJECT OBJECT) so far); evaluate this task with the reference backend (`mint eval libero`)"
                )
            for x in g[1:]:
                if x not in names:
                    names.append(x)
            self.preds.append((kind, names.index(g[1]), names.index(g[2])))
        self.names = names
        m = task.model
        self.bodies = np.array([task.id("body", objects[n]["body"]) for n in names])
        owner = np.full(m.ngeom, len(names), np.int32)  # geoms of no goal object -> the sink index K
        for k, n in enumerate(names):
            for g in objects[n]["contact_geoms"]:
                i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g)
                if i < 0:
                    raise ValueError(f"{task.dir}: object {n}'s contact geom {g!r} is not in the scene")
                owner[i] = k
        self.owner = owner

    def contacts(self, data, num_envs: int):
        """(N, K + 1, K + 1) bool: whether a geom of goal object i touches one of object j, per world."""
        impl = data._impl
        geom, world = impl.contact__geom, impl.contact__worldid
        valid = jnp.arange(geom.shape[0]) < impl.nacon.reshape(-1)[0]
        k = len(self.names) + 1
        a, b = jnp.asarray(self.owner)[geom[:, 0]], jnp.asarray(self.owner)[geom[:, 1]]
        hits = jnp.zeros((num_envs, k, k), bool)
        hits = hits.at[jnp.clip(world, 0, num_envs - 1), a, b].max(valid)
        return hits | jnp.swapaxes(hits, 1, 2)

    def __call__(self, data) -> jnp.ndarray:
        n = data.qpos.shape[0]
        pos = data.xpos[:, self.bodies]  # (N, K, 3)
        touch = self.contacts(data, n)
        ok = jnp.ones((n,), bool)
        for _, a, b in self.preds:  # (On A B): B.check_ontop(A)
            on = (pos[:, b, 2] <= pos[:, a, 2]) & touch[:, b, a]
            on &= jnp.linalg.norm(pos[:, b, :2] - pos[:, a, :2], axis=-1) < ON_XY
            ok &= on
        return ok
