"""A jittable, vmappable pinhole camera for MJX, built on `mujoco.mjx.ray`.

    cam = RayCamera(mj_model, camera="front", size=(64, 64))
    depth, geom_id, rgb = jax.jit(cam.render)(mjx_model, mjx_data)                    # (H,W) f32, (H,W) i32, (H,W,3) u8
    batch = jax.jit(jax.vmap(cam.render, in_axes=(None, 0)))(mjx_model, batched_data)  # over environments

Why: pixels from inside a jitted MJX rollout (vision policies, batched evaluation) without leaving
JAX, on any backend JAX runs on — no OpenGL, no Warp. It is brute force (every ray against every
drawn geom and triangle), so it suits small images of primitives plus coarse meshes.

What it computes
    Rays: the pixel directions are precomputed in the camera frame from the camera's fovy (square
    pixels; MuJoCo's convention: the camera looks along its -z, +y up, +x right; row 0 is the top);
    at call time they are rotated by `d.cam_xmat[cam]` and start at `d.cam_xpos[cam]`, so cameras on
    moving bodies (the 'wrist' camera) follow the robot. `d` must have had kinematics run
    (`mjx.forward` / `mjx.step`).
    depth: z-depth, the distance along the camera's optical axis (as `mujoco.Renderer`'s depth
        rendering), in metres; +inf where the ray hits nothing.
    geom_id: the hit geom's id, -1 where nothing is hit.
    rgb: each hit geom's flat colour — its material's rgba if it has one (times the mean colour of the
        material's RGB texture: the checker table comes out as its average brown), else `geom_rgba`;
        read from the MJX model at call time, so per-environment colour randomisation works — with
        Lambert shading: 0.4 ambient + 0.45 x the model's first light (its direction at construction:
        a world-fixed light) + 0.35 x a headlight. Background black.

Two ways of casting (`method`); both give the same hits (tested against MuJoCo C's `mj_ray`):
    'pinhole' (default)  primitives with `mjx.ray` (one call per pixel, on a model view whose mesh
        geoms are hidden from it); meshes with a shared-origin triangle test: all rays of a pinhole
        camera start at one point, so each triangle's Moller-Trumbore terms reduce to three vectors
        and one scalar, and the test of every ray against every triangle is one (rays x 3) @ (3 x 3F)
        matmul plus elementwise work. Mesh normals are the hit triangles' normals.
    'mjx'  `mjx.ray` per pixel for everything (its mesh path re-derives each triangle per ray; on the
        2-core CPU here 3-5x slower). Mesh normals come from neighbouring hit points.
    Primitive normals are analytic (from the hit point in the geom's frame).

Which geoms: `geomgroup` lists the geom groups drawn (default (0, 3)). For the Panda scene that is the
table, cubes and target (group 0) and the robot's coarse collision geoms (group 3: ~3k triangles,
drawn grey); its visual meshes (group 2) have ~133k triangles, too many for a brute-force test per
pixel. Geoms with alpha 0 (the invisible 'hand_capsule') are skipped, as `mjx.ray` does. `mjx.ray`
has no cylinders, so cylinder geoms (the target disc) are intersected here and merged with its
result; hfields and SDFs are not drawn.

Memory: `chunk` (rays per `lax.map` step, default 128; None: all at once) bounds the (rays x
triangles) intermediates; under `vmap` each step holds chunk x N_envs x 3F floats.

Precision: this module's own products ask for full f32 (`Precision.HIGHEST`); `mjx.ray`'s use JAX's
default, which on recent NVIDIA GPUs may be TF32 (wrap calls in `jax.default_matmul_precision("highest")`
for exact primitive hits there).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mint_jax.sim.mjx_import import mjx

_AMBIENT, _KEY, _HEAD = 0.4, 0.45, 0.35
_HI = jax.lax.Precision.HIGHEST  # full f32 products: GPUs' default (TF32) would misplace hits at triangle edges


def _cylinder_dist(size, pnt, vec):
    """Distance along vec from pnt to a cylinder (radius size[0], half-height size[1]) in its frame; inf if missed."""
    r, h = size[0], size[1]
    a = vec[0] ** 2 + vec[1] ** 2
    b = vec[0] * pnt[0] + vec[1] * pnt[1]
    c = pnt[0] ** 2 + pnt[1] ** 2 - r * r
    det = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(det, 0.0))
    safe_a = jnp.where(a > mujoco.mjMINVAL, a, 1.0)
    best = jnp.inf
    for x in ((-b - sq) / safe_a, (-b + sq) / safe_a):  # round side
        ok = (a > mujoco.mjMINVAL) & (det >= 0) & (x >= 0) & (jnp.abs(pnt[2] + x * vec[2]) <= h)
        best = jnp.minimum(best, jnp.where(ok, x, jnp.inf))
    safe_vz = jnp.where(jnp.abs(vec[2]) > mujoco.mjMINVAL, vec[2], 1.0)
    for side in (h, -h):  # flat caps
        x = (side - pnt[2]) / safe_vz
        p = pnt[:2] + x * vec[:2]
        ok = (jnp.abs(vec[2]) > mujoco.mjMINVAL) & (x >= 0) & (p @ p <= r * r)
        best = jnp.minimum(best, jnp.where(ok, x, jnp.inf))
    return best


class RayCamera:
    """Ray-cast camera over an MJX model; see the module docstring. `render` is pure: jit / vmap it."""

    def __init__(
        self,
        mj_model: mujoco.MjModel,
        camera: str | int = "front",
        size=(64, 64),
        geomgroup=(0, 3),
        chunk: int | None = 128,
        method: str = "pinhole",
    ):
        m = mj_model
        if method not in ("pinhole", "mjx"):
            raise ValueError(f"method must be 'pinhole' or 'mjx', got {method!r}")
        self.method = method
        self.cam_id = camera if isinstance(camera, int) else mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if not 0 <= self.cam_id < m.ncam:
            raise ValueError(f"no camera {camera!r} in the model (it has {m.ncam})")
        if np.ndim(size) != 1 or len(size) != 2 or min(size) <= 0:
            raise ValueError(f"size must be (height, width) with positive entries, got {size!r}")
        self.height, self.width = int(size[0]), int(size[1])
        self.chunk = chunk
        groups = set(int(g) for g in geomgroup)
        if not groups <= set(range(mujoco.mjNGROUP)):
            raise ValueError(f"geomgroup entries must be in 0..{mujoco.mjNGROUP - 1}, got {geomgroup!r}")
        self.geomgroup = tuple(g in groups for g in range(mujoco.mjNGROUP))

        # pixel directions in the camera frame, unit length; row 0 is the top of the image
        h, w = self.height, self.width
        t = np.tan(np.deg2rad(m.cam_fovy[self.cam_id]) / 2)
        ys = (1 - 2 * (np.arange(h) + 0.5) / h) * t
        xs = (2 * (np.arange(w) + 0.5) / w - 1) * t * w / h
        X, Y = np.meshgrid(xs, ys)
        dirs = np.stack([X, Y, -np.ones_like(X)], -1).reshape(-1, 3)
        self.dirs_cam = (dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)).astype(np.float32)  # (H*W, 3)

        # cylinders in the drawn groups (mjx.ray skips them)
        in_group = np.array([self.geomgroup[int(np.clip(g, 0, mujoco.mjNGROUP - 1))] for g in m.geom_group])
        self.cyl_ids = np.nonzero(in_group & (m.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER))[0]

        # 'pinhole': mesh triangles of the drawn groups in their geoms' frames, and a geom_type array in
        # which meshes are retyped as hfields, which `mjx.ray` skips (it has no hfield test)
        mesh_ids = np.nonzero(in_group & (m.geom_type == mujoco.mjtGeom.mjGEOM_MESH))[0]
        tris, owner = [], []
        for g in mesh_ids:
            k = m.geom_dataid[g]
            v = m.mesh_vert[m.mesh_vertadr[k] : m.mesh_vertadr[k] + m.mesh_vertnum[k]]
            f = m.mesh_face[m.mesh_faceadr[k] : m.mesh_faceadr[k] + m.mesh_facenum[k]]
            tris.append(v[f])
            owner.append(np.full(len(f), g))
        self.tri_local = np.concatenate(tris).astype(np.float32) if tris else np.zeros((0, 3, 3), np.float32)
        self.tri_geom = np.concatenate(owner).astype(np.int32) if owner else np.zeros((0,), np.int32)
        self.prim_geom_type = np.where(
            m.geom_type == mujoco.mjtGeom.mjGEOM_MESH, int(mujoco.mjtGeom.mjGEOM_HFIELD), m.geom_type
        ).astype(m.geom_type.dtype)

        # mean RGB of each material's colour texture (1 where a material has none)
        tex_mean = np.ones((max(m.nmat, 1), 3), np.float32)
        for i in range(m.nmat):
            tid = int(np.atleast_1d(m.mat_texid[i])[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
            if tid >= 0 and m.tex_nchannel[tid] >= 3:
                n = m.tex_width[tid] * m.tex_height[tid] * m.tex_nchannel[tid]
                px = m.tex_data[m.tex_adr[tid] : m.tex_adr[tid] + n].reshape(-1, m.tex_nchannel[tid])
                tex_mean[i] = px[:, :3].mean(0) / 255.0
        self.tex_mean = tex_mean

        # direction the first light shines (world frame, at the model's initial state); else none
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        if m.nlight:
            L = np.asarray(d.light_xdir[0], np.float64)
            self.light_dir = (L / max(np.linalg.norm(L), 1e-9)).astype(np.float32)
        else:
            self.light_dir = None

    # ------------------------------------------------------------------ rendering
    @staticmethod
    def _drawn(m: mjx.Model, ids):
        """mjx.ray's colour filter: a geom is hit unless its (material's) alpha is 0."""
        matid = jnp.asarray(m.geom_matid)[ids]
        ok = (matid != -1) | (m.geom_rgba[ids, 3] != 0)
        return ok & ((matid == -1) | (m.mat_rgba[jnp.maximum(matid, 0), 3] != 0))

    def _map(self, fn, xs):
        if self.chunk is None or self.chunk >= xs.shape[0]:
            return jax.vmap(fn)(xs)
        return jax.lax.map(fn, xs, batch_size=self.chunk)

    def _cast(self, m: mjx.Model, d: mjx.Data, org, vecs):
        """World ray directions (P, 3) from org -> distance (P,) (inf: miss), geom id (P,) (-1: miss),
        and, for 'pinhole', the hit triangle's world normal (P, 3) (zero where no mesh is hit)."""
        mp = m if self.method == "mjx" else m.replace(geom_type=self.prim_geom_type)
        cyl = self.cyl_ids
        if cyl.size:
            cR, cpos = d.geom_xmat[cyl], d.geom_xpos[cyl]
            clp = jnp.einsum("gji,gj->gi", cR, org - cpos, precision=_HI)  # ray origin in each cylinder frame
            cdrawn = self._drawn(m, cyl)
        pin = self.method == "pinhole" and self.tri_geom.size > 0
        if pin:  # shared-origin Moller-Trumbore terms of every triangle, in the world frame
            tg = self.tri_geom
            tri = jnp.einsum("fij,fkj->fki", d.geom_xmat[tg], jnp.asarray(self.tri_local), precision=_HI)
            tri = tri + d.geom_xpos[tg][:, None]
            e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
            T = org - tri[:, 0]
            A, B, Q = jnp.cross(e2, e1), jnp.cross(e2, T), jnp.cross(T, e1)
            tn = jnp.sum(e2 * Q, -1)
            M = jnp.concatenate([A, B, Q], 0).T  # (3, 3F)
            tdrawn = self._drawn(m, tg)
            nrm = A / jnp.maximum(jnp.linalg.norm(A, axis=-1, keepdims=True), 1e-12)
            F = tg.shape[0]

        def one(v):
            dist, gid = mjx.ray(mp, d, org, v, geomgroup=self.geomgroup)
            dist = jnp.where(gid >= 0, dist, jnp.inf)
            n = jnp.zeros(3, dist.dtype)
            if cyl.size:
                cd = jax.vmap(_cylinder_dist)(m.geom_size[cyl], clp, jnp.einsum("gji,j->gi", cR, v, precision=_HI))
                cd = jnp.where(cdrawn, cd, jnp.inf)
                k = jnp.argmin(cd)
                closer = cd[k] < dist
                dist, gid = jnp.where(closer, cd[k], dist), jnp.where(closer, jnp.asarray(cyl)[k], gid)
            if pin:
                s = jnp.matmul(v, M, precision=_HI)
                det, ub, vb = s[:F], s[F : 2 * F], s[2 * F :]
                ok = jnp.abs(det) > 1e-12
                inv = 1.0 / jnp.where(ok, det, 1.0)
                u, w, t = ub * inv, vb * inv, tn * inv
                ok &= (u >= 0) & (w >= 0) & (u + w <= 1) & (t >= 0) & tdrawn
                t = jnp.where(ok, t, jnp.inf)
                k = jnp.argmin(t)
                closer = t[k] < dist
                dist = jnp.where(closer, t[k], dist)
                gid = jnp.where(closer, jnp.asarray(tg)[k], gid)
                n = jnp.where(closer, nrm[k], n)
            return dist, gid, n

        return self._map(one, vecs)

    def _normals(self, m: mjx.Model, d: mjx.Data, gid, pts, vecs, tri_n):
        """Unit world normals (H, W, 3) at the hit points, facing the camera. tri_n: the hit
        triangles' normals ('pinhole'; zero elsewhere), used where the hit geom is a mesh."""
        g = jnp.maximum(gid, 0)
        R, pos, size = d.geom_xmat[g], d.geom_xpos[g], m.geom_size[g]  # (H, W, ...)
        p = jnp.einsum("hwji,hwj->hwi", R, pts - pos, precision=_HI)  # hit point in the geom frame
        T = mujoco.mjtGeom
        gtype = jnp.asarray(m.geom_type)[g]
        z = jnp.zeros_like(p)
        ez = z.at[..., 2].set(1.0)
        ratio = jnp.abs(p) / jnp.maximum(size, 1e-9)
        k = jnp.argmax(ratio, axis=-1)
        box = jax.nn.one_hot(k, 3, dtype=p.dtype) * jnp.sign(jnp.take_along_axis(p, k[..., None], -1))
        cap = p - z.at[..., 2].set(jnp.clip(p[..., 2], -size[..., 1], size[..., 1]))
        radial = jnp.linalg.norm(p[..., :2], axis=-1) / jnp.maximum(size[..., 0], 1e-9)
        cyl_cap = jnp.abs(p[..., 2]) / jnp.maximum(size[..., 1], 1e-9) > radial
        cyl = jnp.where(cyl_cap[..., None], ez * jnp.sign(p[..., 2:3]), p.at[..., 2].set(0.0))
        local = jnp.select(
            [
                (gtype == int(t))[..., None]
                for t in (
                    T.mjGEOM_PLANE,
                    T.mjGEOM_SPHERE,
                    T.mjGEOM_CAPSULE,
                    T.mjGEOM_ELLIPSOID,
                    T.mjGEOM_CYLINDER,
                    T.mjGEOM_BOX,
                )
            ],
            [ez, p, cap, p / jnp.maximum(size, 1e-9) ** 2, cyl, box],
            z,
        )
        n = jnp.einsum("hwij,hwj->hwi", R, local, precision=_HI)
        n = jnp.where((gtype == int(T.mjGEOM_MESH))[..., None], tri_n, n)

        # no normal yet ('mjx' meshes): from the neighbouring hit points on the same geom
        def diff(axis):
            fwd = jnp.roll(pts, -1, axis) - pts
            bwd = pts - jnp.roll(pts, 1, axis)
            same_f = jnp.roll(gid, -1, axis) == gid
            same_b = jnp.roll(gid, 1, axis) == gid
            if axis == 0:
                same_f, same_b = same_f.at[-1].set(False), same_b.at[0].set(False)
            else:
                same_f, same_b = same_f.at[:, -1].set(False), same_b.at[:, 0].set(False)
            return jnp.where(same_f[..., None], fwd, jnp.where(same_b[..., None], bwd, 0.0))

        ss = jnp.cross(jnp.nan_to_num(diff(1), posinf=0.0, neginf=0.0), jnp.nan_to_num(diff(0), posinf=0.0, neginf=0.0))
        n = jnp.where((jnp.linalg.norm(n, axis=-1) > 1e-9)[..., None], n, ss)
        nn = jnp.linalg.norm(n, axis=-1, keepdims=True)
        n = jnp.where(nn > 1e-12, n / jnp.maximum(nn, 1e-12), -vecs)  # no estimate: face the camera
        return jnp.where((jnp.sum(n * vecs, -1) > 0)[..., None], -n, n)

    def render(self, m: mjx.Model, d: mjx.Data):
        """One environment -> (depth (H, W) float32, geom_id (H, W) int32, rgb (H, W, 3) uint8)."""
        h, w = self.height, self.width
        R = d.cam_xmat[self.cam_id].reshape(3, 3)
        org = d.cam_xpos[self.cam_id]
        dirs_cam = jnp.asarray(self.dirs_cam)
        vecs = jnp.matmul(dirs_cam, R.T, precision=_HI)  # (P, 3) world directions
        dist, gid, tri_n = self._cast(m, d, org, vecs)
        hit = gid >= 0
        depth = jnp.where(hit, dist * -dirs_cam[:, 2], jnp.inf).reshape(h, w).astype(jnp.float32)
        gid = jnp.where(hit, gid, -1).reshape(h, w).astype(jnp.int32)
        vecs = vecs.reshape(h, w, 3)
        pts = org + jnp.where(hit, dist, 0.0).reshape(h, w, 1) * vecs

        g = jnp.maximum(gid, 0)
        matid = jnp.asarray(m.geom_matid)[g]
        base = jnp.where(
            (matid >= 0)[..., None],
            m.mat_rgba[jnp.maximum(matid, 0), :3] * jnp.asarray(self.tex_mean)[jnp.maximum(matid, 0)],
            m.geom_rgba[g, :3],
        )
        n = self._normals(m, d, gid, pts, vecs, tri_n.reshape(h, w, 3))
        shade = _AMBIENT + _HEAD * jnp.maximum(0.0, -jnp.sum(n * vecs, -1))
        if self.light_dir is not None:
            shade = shade + _KEY * jnp.maximum(0.0, -jnp.sum(n * jnp.asarray(self.light_dir), -1))
        rgb = jnp.clip(base * jnp.minimum(shade, 1.0)[..., None], 0.0, 1.0)
        rgb = jnp.where((gid >= 0)[..., None], rgb, 0.0)
        return depth, gid, (rgb * 255.0 + 0.5).astype(jnp.uint8)
