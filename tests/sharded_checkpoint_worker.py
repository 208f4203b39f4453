"""One process of the sharded checkpoint test (started by tests/test_sharded_checkpoint.py).

usage: sharded_checkpoint_worker.py ROLE PROCESS_ID NUM_PROCESSES PORT WORKDIR OUT_JSON
ROLE 'save': place a tiny train state on a (data 1, fsdp 8) mesh (`host_to_global`, as `FsdpPlacement.put_state`
does), save it with the trainer's `save_train_state` into WORKDIR/checkpoints, then restore it (`restore_train_state`
+ `host_to_global`, the trainer's --resume path). ROLE 'restore': only the restore. Either writes what the test
asserts on: the live layouts before the save and after the restore, and whether every restored leaf, and every
shard this process holds, is bit-identical to the state that was saved.

With 2 processes x 4 devices the fsdp axis spans both processes: each holds 4 of a split leaf's 8 shards and writes
only those, so neither process ever has a whole split leaf on its devices.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import sys

import numpy as np

MESH = {"data": 1, "fsdp": 8}
MIN_SIZE_MB = 4 / 1024  # 4 KiB: the small leaves stay replicated
STEP = 7
ITEMS = ("params", "tokenizer", "train_state", "assets")  # mint_jax/train/policy.py's checkpoint items

# param -> (shape, dtype, the array axis split over "fsdp" by sharding.py's rules at 4 KiB on 8 devices), by hand
PARAMS = {
    "layers/w": ((2, 16, 64), "float32", 2),  # 8 KiB: the largest axis divisible by 8 (not the layer axis)
    "layers/only_layer_axis": ((8, 3, 171), "float32", 0),  # 16 KiB: the layer axis is the only divisible one
    "embed": ((128, 16), "bfloat16", 0),  # 4 KiB: exactly the threshold
    "head/kernel": ((64, 8), "float32", None),  # 2 KiB: under the threshold
    "head/bias": ((64,), "float32", None),
    "odd": ((6, 250), "float32", None),  # 5.9 KiB but no axis divisible by 8
}


def _nest(flat: dict) -> dict:
    out: dict = {}
    for path, v in flat.items():
        *parents, leaf = path.split("/")
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = v
    return out


def host_state() -> dict:
    """The state every process builds alike: random params, an AdamW state (the trainer's optimizer) with random
    moments, EMA params, step and rng; numpy leaves (bfloat16 through ml_dtypes)."""
    import jax
    import ml_dtypes

    from mint_jax.train.config import OptimConfig
    from mint_jax.train.optim import make_optimizer

    gen = np.random.default_rng(0)

    def rand(shape, dtype):
        x = gen.standard_normal(shape).astype(np.float32)
        return x.astype(ml_dtypes.bfloat16) if dtype == "bfloat16" else x.astype(dtype)

    params = _nest({k: rand(shape, dtype) for k, (shape, dtype, _) in PARAMS.items()})
    opt_state = make_optimizer(OptimConfig()).init(params)
    opt_state = jax.tree.map(
        lambda x: (
            gen.integers(1, 1000, np.shape(x)).astype(x.dtype)
            if np.issubdtype(x.dtype, np.integer)
            else rand(np.shape(x), str(x.dtype))
        ),
        opt_state,
    )
    return {
        "step": np.int32(STEP),
        "params": params,
        "opt_state": jax.tree.map(np.asarray, opt_state),
        "ema_params": _nest({k: rand(shape, dtype) for k, (shape, dtype, _) in PARAMS.items()}),
        "rng": np.asarray([12345, 678], np.uint32),
    }


def expected_spec(path: str) -> list:
    """The PartitionSpec (as a list without trailing Nones) of a state leaf, from PARAMS."""
    for key, (_, _, axis) in PARAMS.items():  # params/<key>, ema_params/<key>, opt_state/.../mu|nu/<key>
        if axis is not None and path.endswith("/" + key):
            return [None] * axis + ["fsdp"]
    return []


def _layout(tree) -> dict:
    import jax

    from mint_jax import sharding as sh

    out = {}
    for p, x in jax.tree_util.tree_leaves_with_path(tree):
        spec = [None if e is None else e if isinstance(e, str) else list(e) for e in x.sharding.spec]
        while spec and spec[-1] is None:
            spec.pop()
        out[sh.path_str(p)] = {"spec": spec, "mesh": dict(x.sharding.mesh.shape)}
    return out


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _shards_match(live, host) -> bool:
    """Every shard on this process's devices holds exactly the host value's slice."""
    import jax

    return all(
        _same(s.data, np.asarray(h)[s.index])
        for x, h in zip(jax.tree.leaves(live), jax.tree.leaves(host))
        for s in x.addressable_shards
    )


def _local_shards(tree) -> dict:
    """{path: the distinct index ranges this process's devices hold ([[start, stop] per axis] each)}."""
    import jax

    from mint_jax import sharding as sh

    out = {}
    for p, x in jax.tree_util.tree_leaves_with_path(tree):
        idx = {
            tuple((s.start or 0, x.shape[i] if s.stop is None else s.stop) for i, s in enumerate(sh_.index))
            for sh_ in x.addressable_shards
        }
        out[sh.path_str(p)] = sorted([list(r) for r in i] for i in idx)
    return out


def digest(tree) -> str:
    import jax

    h = hashlib.sha256()
    for x in jax.tree.leaves(tree):
        x = np.asarray(x)
        h.update(f"{x.dtype}{x.shape}".encode() + x.tobytes())
    return h.hexdigest()


def main(role, pid, nproc, port, workdir, out):
    import jax

    if nproc > 1:
        jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=nproc, process_id=pid)
    from mint_jax import sharding as sh
    from mint_jax.files import checkpoint_manager as manager
    from mint_jax.train.common import host_to_global, restore_train_state, save_train_state

    mesh = sh.make_mesh(**MESH)
    host = host_state()
    shardings = sh.param_shardings(host, mesh, min_size_mb=MIN_SIZE_MB)
    mgr = manager(pathlib.Path(workdir) / "checkpoints", max_to_keep=3, item_names=ITEMS)
    rec = {
        "process_count": jax.process_count(),
        "devices": jax.device_count(),
        "local_devices": jax.local_device_count(),
        "mesh": dict(mesh.shape),
    }
    if role == "save":
        state = host_to_global(host, shardings)
        rec["saved_layout"] = _layout(state)
        rec["saved_shards_match"] = _shards_match(state, host)
        rec["local_shards"] = _local_shards(state)
        tok = host_to_global(
            {"codebook": np.arange(12, dtype=np.float32).reshape(3, 4)}, {"codebook": sh.replicated(mesh)}
        )
        rec["saved_step"] = save_train_state(
            mgr, state, {"source": {"kind": "test"}}, extra={"tokenizer": tok}, wait=True
        )
    mgr.close()  # restore through a fresh manager: from what is on disk
    mgr = manager(pathlib.Path(workdir) / "checkpoints", max_to_keep=3, create=False, item_names=ITEMS)
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), host)
    restored_host = restore_train_state(mgr, target, mgr.latest_step())
    mgr.close()
    rec["restored_step"] = int(restored_host["step"])
    rec["restored_equal"] = {
        sh.path_str(p): _same(a, b)
        for (p, a), b in zip(jax.tree_util.tree_leaves_with_path(restored_host), jax.tree.leaves(host))
    }
    rec["restored_treedef_equal"] = jax.tree.structure(restored_host) == jax.tree.structure(host)
    rec["digest_saved"], rec["digest_restored"] = digest(host), digest(restored_host)
    restored = host_to_global(restored_host, shardings)
    rec["restored_layout"] = _layout(restored)
    rec["restored_shards_match"] = _shards_match(restored, host)
    pathlib.Path(out).write_text(json.dumps(rec))
    if nproc > 1:
        jax.distributed.shutdown()


if __name__ == "__main__":
    role, pid, nproc, port, workdir, out = sys.argv[1:7]
    main(role, int(pid), int(nproc), port, workdir, out)
