"""A LIBERO task's goal (its BDDL `:goal`, all predicates must hold) as a jitted function of batched MJX-Warp data.

    check = GoalCheck(task)
    done = check(state.data)          # (N,) bool, from the poses and contacts the data holds

Written from LIBERO's own predicates (`envs/predicates/base_predicates.py`, `envs/object_states/
base_object_states.py`) and robosuite's `check_contact`:

- `(On A B)`, B an object: B.check_ontop(A) = B's body z <= A's body z, a contact between any of B's and A's
  contact geoms (robosuite's list of contacts, margins included), and |A - B| in x, y < 0.03 m;
- `(In A R)`, R a region (a site object): R.check_contact(A) is always True, R.check_contain(A) = A's body position
  strictly inside R's box of half-sizes |R_mat @ size| around R's site, reaching 0.01 m further down.

- `(Open X)`, `(Close X)`, `(TurnOn X)`, `(TurnOff X)`, X an object or a region of one: the object's own test of
  each of X's joints (any joint for open / turn-on, all for close / turn-off), as intervals of the joint's position
  that the export sampled from LIBERO's functions (thresholds; ends refined to 1e-9).

The other predicates (`In` a container object, `On` a region) are not implemented yet: such a task is refused by
name, for the reference backend (`mint eval libero`). Contacts: Warp keeps every world's contacts in one buffer
(`contact__geom`, `contact__worldid`, the first `nacon` valid), so the check runs on the batched data, not inside
a vmap.
"""

from __future__ import annotations

import jax.numpy as jnp
import mujoco
import numpy as np

from mint_jax.sim.libero.task import LiberoTask

ON_XY = 0.03  # LIBERO's check_ontop: the two bodies' x, y within this distance
REGION_BELOW = 0.01  # a region's in_box reaches this far below its box
ARTICULATION = ("open", "close", "turnon", "turnoff")
ANY_JOINT = ("open", "turnon")  # LIBERO: these hold when any joint's test does; close / turnoff when all do


def _bounds(intervals) -> tuple[np.ndarray, np.ndarray]:
    """[[lo, hi], ...] (None: unbounded) -> (lo, hi) arrays; no interval -> one that holds nowhere."""
    if not intervals:
        return np.array([np.inf], np.float32), np.array([-np.inf], np.float32)
    lo = np.array([-np.inf if a is None else a for a, _ in intervals], np.float32)
    hi = np.array([np.inf if b is None else b for _, b in intervals], np.float32)
    return lo, hi


class GoalCheck:
    def __init__(self, task: LiberoTask):
        self.task = task
        objects = {**task.meta.get("fixtures", {}), **task.meta["objects"]}
        sites = task.meta.get("sites", {})
        goal = [[str(x) for x in g] for g in task.meta["goal"]]
        names: list[str] = []
        self.preds, regions = [], []
        arts = task.meta.get("articulation", {})
        self.arts = []
        for g in goal:
            kind = g[0].lower()
            if kind in ARTICULATION and len(g) == 2 and f"{kind} {g[1]}" in arts:
                art = arts[f"{kind} {g[1]}"]
                self.preds.append(("joint", kind, len(self.arts)))
                self.arts.append((np.asarray(art["qpos_adr"]), [_bounds(t) for t in art["true"]]))
                continue
            ok = len(g) == 3 and g[1] in objects
            ok &= (kind == "on" and g[2] in objects) or (kind == "in" and g[2] in sites)
            if not ok:
                raise NotImplementedError(
                    f"task {task.name}: goal predicate {tuple(g)} is not implemented in the MJX backend (it checks "
                    "(On OBJECT OBJECT), (In OBJECT REGION), Open / Close / TurnOn / TurnOff so far); evaluate this "
                    "task with the reference backend (`mint eval libero`)"
                )
            if g[1] not in names:
                names.append(g[1])
            if kind == "on":
                if g[2] not in names:
                    names.append(g[2])
                self.preds.append((kind, names.index(g[1]), names.index(g[2])))
            else:
                regions.append(g[2])
                self.preds.append((kind, names.index(g[1]), len(regions) - 1))
        self.names = names
        m = task.model
        self.sites = np.array([task.id("site", sites[r]["site"]) for r in regions], np.int32)
        self.site_size = np.array([sites[r]["size"] for r in regions], np.float32).reshape(-1, 3)
        self.bodies = np.array([task.id("body", objects[n]["body"]) for n in names], np.int32)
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
        for kind, a, b in self.preds:
            if kind == "joint":  # a = open / close / turnon / turnoff, b = its index in self.arts
                adr, bounds = self.arts[b]
                q = data.qpos[:, adr]  # (N, joints)
                per = jnp.stack(
                    [
                        jnp.any((q[:, j, None] >= lo) & (q[:, j, None] <= hi), axis=-1)
                        for j, (lo, hi) in enumerate(bounds)
                    ],
                    axis=-1,
                )
                ok &= jnp.any(per, axis=-1) if a in ANY_JOINT else jnp.all(per, axis=-1)
            elif kind == "on":  # (On A B): B.check_ontop(A)
                on = (pos[:, b, 2] <= pos[:, a, 2]) & touch[:, b, a]
                on &= jnp.linalg.norm(pos[:, b, :2] - pos[:, a, :2], axis=-1) < ON_XY
                ok &= on
            else:  # (In A REGION): the region's in_box(A's body position); a region's contact check is always True
                centre = data.site_xpos[:, self.sites[b]]
                mat = data.site_xmat[:, self.sites[b]].reshape(n, 3, 3)
                half = jnp.abs(mat @ jnp.asarray(self.site_size[b]))
                lo = (centre - half).at[:, 2].add(-REGION_BELOW)
                ok &= jnp.all((pos[:, a] > lo) & (pos[:, a] < centre + half), axis=-1)
        return ok
