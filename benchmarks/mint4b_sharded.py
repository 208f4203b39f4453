"""MINT-4B on a (data, fsdp) mesh: the full-size train step compiled for N devices without allocating the
model, and (with --check-losses) a small config trained on a 2 x 4 mesh against one device.

What it does
    compile (default): the preset's policy (default `mint4b_bridge`: SigLIP So400m + Gemma-2B + Gemma-300M,
        3.35B params) -> abstract train state (`jax.eval_shape`: fp32 params + AdamW moments + step + rng,
        no EMA copy) -> `mint_jax/sharding.py` specs -> the sharded init and the train step (explicit in/out
        shardings, state donated) lowered and compiled for the mesh (`jit(...).lower(...).compile()`).
        Nothing of the model's size is ever allocated. Reports total state bytes, per-device state bytes
        from the specs (≈ total / fsdp), XLA's per-device memory analysis of the step, compile times.
    --check-losses: `mint4b_dummy`'s policy (with `min_size_mb` 0, so even tiny leaves are sharded)
        trained `--steps` steps on one device and on a `--mesh` mesh from the same init and batches;
        reports both loss sequences and the largest relative difference.

Run (fake CPU devices are set up by the script itself):
    python benchmarks/mint4b_sharded.py --devices 8 --fsdp 8 --batch 32
    python benchmarks/mint4b_sharded.py --check-losses --mesh 2x4
One JSON line on stdout; progress on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time


def _args():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="mint4b_bridge", help="policy preset (configs/policy.py)")
    ap.add_argument("--devices", type=int, default=8, help="fake CPU devices (ignored on an accelerator)")
    ap.add_argument("--fsdp", type=int, default=8)
    ap.add_argument("--batch", type=int, default=32, help="global batch of the compiled step")
    ap.add_argument("--check-losses", action="store_true")
    ap.add_argument("--mesh", default="2x4", help="data x fsdp for --check-losses")
    ap.add_argument("--steps", type=int, default=4)
    return ap.parse_args()


ARGS = _args() if __name__ == "__main__" else None
if ARGS is not None and "--xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={ARGS.devices}"
    ).strip()

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def pieces(pcfg, optim, batch: int):
    """(init_fn(key) -> state, step(state, batch) -> (state, metrics), abstract batch, SDAT config)."""
    from mint_jax.policy.model import build_policy
    from mint_jax.policy.observation import dummy_observation
    from mint_jax.tokenizer.config import ActionLayout, SDATConfig
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train.common import struct_of
    from mint_jax.train.policy import _optimizer, train_step_fn

    horizon = 16 if pcfg.code_dim == 32 else 8
    scfg = SDATConfig(
        horizon=horizon,
        codebook_size=pcfg.codebook_size,
        code_dim=pcfg.code_dim,
        scales=pcfg.scales,
        **(
            {}
            if horizon == 16
            else {
                "ch": 24,
                "ch_mult": (1, 2),
                "num_res_blocks": 1,
                "layout": ActionLayout.single_arm(gripper_threshold=0.5, gripper_values=(0.0, 1.0)),
            }
        ),
    )
    policy = build_policy(pcfg)
    obs1 = dummy_observation(pcfg, 1)
    tf_in = jnp.zeros((1, pcfg.num_action_tokens - pcfg.scales[0], pcfg.code_dim), jnp.float32)
    init_params = lambda k: policy.init(k, obs1, tf_in)["params"]  # noqa: E731
    struct = struct_of(jax.eval_shape(init_params, jax.random.PRNGKey(0)))
    tx = _optimizer(optim, struct, pcfg.freeze)

    def init_fn(key):
        k1, k2 = jax.random.split(key)
        p = init_params(k1)
        return {"step": jnp.zeros((), jnp.int32), "params": p, "opt_state": tx.init(p), "rng": k2}

    raw = train_step_fn(pcfg, scfg, optim, struct, False)
    step = lambda state, b: raw(state, b["tok"], b["obs"], b["actions"], np.int32(1000))  # noqa: E731
    tok = jax.eval_shape(lambda: SDAT(scfg).init(jax.random.PRNGKey(0), jnp.zeros((1, horizon, 7)))["params"])
    obs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), dummy_observation(pcfg, batch))
    ab = {"tok": tok, "obs": obs, "actions": jax.ShapeDtypeStruct((batch, horizon, 7), jnp.float32)}
    return init_fn, step, ab, scfg


def batch_shardings(mesh, ab):
    from mint_jax import sharding as sh

    return {"tok": sh.replicated(mesh), "obs": sh.batch_sharding(mesh), "actions": sh.batch_sharding(mesh)}


def compile_check(args) -> dict:
    from mint_jax import sharding as sh
    from mint_jax.configs.policy import get_preset

    cfg = get_preset(args.config)
    pcfg = cfg.policy
    n = len(jax.devices())
    mesh = sh.make_mesh(data=n // args.fsdp, fsdp=args.fsdp)
    init_fn, step, ab, _ = pieces(pcfg, cfg.optim, args.batch)
    key = jax.random.PRNGKey(0)
    abstract = jax.eval_shape(init_fn, key)
    shardings = sh.param_shardings(abstract, mesh)
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(abstract["params"]))
    total = sh.tree_bytes(abstract)
    per_dev = sh.bytes_per_device(abstract, shardings)
    log(
        f"{args.config}: {n_params / 1e9:.3f}B params, state {total / 2**30:.1f} GiB total, "
        f"{per_dev / 2**30:.2f} GiB per device on {dict(mesh.shape)}"
    )
    t0 = time.perf_counter()
    with sh.use_mesh(mesh):
        jax.jit(init_fn, in_shardings=sh.replicated(mesh), out_shardings=shardings).lower(key).compile()
    t_init = time.perf_counter() - t0
    log(f"  sharded init compiled in {t_init:.0f}s")
    t0 = time.perf_counter()
    compiled = sh.jit_train_step(step, shardings, batch_shardings(mesh, ab), mesh).lower(abstract, ab).compile()
    t_step = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    mem = {
        k: int(getattr(mem, k))
        for k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes", "alias_size_in_bytes")
        if mem is not None and hasattr(mem, k)
    }
    log(f"  train step compiled in {t_step:.0f}s; XLA per-device memory {mem}")
    return {
        "config": args.config,
        "mesh": dict(mesh.shape),
        "batch": args.batch,
        "params": n_params,
        "state_bytes_total": total,
        "state_bytes_per_device": per_dev,
        "per_device_over_total": per_dev / total,
        "xla_memory_per_device": mem,
        "compile_s": {"init": t_init, "train_step": t_step},
        "device_kind": jax.devices()[0].device_kind,
        "jax": jax.__version__,
    }


def check_losses(args) -> dict:
    from mint_jax import sharding as sh
    from mint_jax.configs.policy import get_preset

    cfg = get_preset("mint4b_dummy")
    d, f = (int(x) for x in args.mesh.split("x"))
    init_fn, step, ab, scfg = pieces(cfg.policy, cfg.optim, 8)
    rng = np.random.default_rng(0)
    from mint_jax.tokenizer.model import SDAT

    tok = jax.jit(SDAT(scfg).init)(jax.random.PRNGKey(1), jnp.zeros((1, scfg.horizon, 7)))["params"]

    def batch(i):
        r = np.random.default_rng(i)
        obs = jax.tree.map(
            lambda s: (
                r.integers(0, 256, s.shape)
                if s.dtype == np.uint8
                else np.ones(s.shape)
                if s.dtype == np.bool_
                else r.integers(1, 200, s.shape)
                if s.dtype == np.int32
                else r.normal(size=s.shape)
            ).astype(s.dtype),
            ab["obs"],
        )
        return {"tok": tok, "obs": obs, "actions": r.uniform(-1, 1, ab["actions"].shape).astype(np.float32)}

    del rng
    losses = {}
    for name, mesh_shape in (("one_device", (1, 1)), (args.mesh, (d, f))):
        mesh = sh.make_mesh(
            data=mesh_shape[0], fsdp=mesh_shape[1], devices=jax.devices()[: mesh_shape[0] * mesh_shape[1]]
        )
        state, shardings = sh.init_sharded(init_fn, jax.random.PRNGKey(0), mesh=mesh, min_size_mb=0.0)
        fn = sh.jit_train_step(step, shardings, batch_shardings(mesh, ab), mesh)
        out = []
        for i in range(args.steps):
            state, m = fn(state, batch(i))
            out.append(float(m["total"]))
        n_sharded = sum(1 for x in jax.tree.leaves(state["params"]) if any(a is not None for a in x.sharding.spec))
        losses[name] = {"losses": out, "sharded_param_leaves": n_sharded}
        log(f"  {name}: losses {out} ({n_sharded} sharded param leaves)")
    a, b = np.asarray(losses["one_device"]["losses"]), np.asarray(losses[args.mesh]["losses"])
    return {"check": "losses", "mesh": args.mesh, **losses, "max_rel_diff": float(np.max(np.abs(a - b) / np.abs(a)))}


if __name__ == "__main__":
    res = check_losses(ARGS) if ARGS.check_losses else compile_check(ARGS)
    print(json.dumps(res))
