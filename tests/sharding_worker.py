"""The 8-device half of tests/test_sharding.py (started by it with 8 fake CPU devices).

usage: XLA_FLAGS=--xla_force_host_platform_device_count=8 sharding_worker.py OUT_JSON
Builds meshes, trains a small MLP with optax AdamW for 5 steps on one device and on a 2 x 4
(data x fsdp) mesh, and writes what the test asserts on as one JSON object.
"""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mint_jax import sharding as sh
from mint_jax.errors import ConfigError

out = {"devices": jax.device_count()}
assert jax.device_count() == 8, "start this worker with --xla_force_host_platform_device_count=8"

# ---- meshes
out["mesh_default"] = dict(sh.make_mesh().shape)
out["mesh_fsdp4"] = dict(sh.make_mesh(fsdp=4).shape)
out["mesh_fsdp_rest"] = dict(sh.make_mesh(data=2, fsdp=-1).shape)
out["mesh_devices"] = [d.id for d in sh.make_mesh(data=2, fsdp=4).devices.flat]
errors = {}
for name, kw in {"fsdp3": dict(fsdp=3), "4x4": dict(data=4, fsdp=4)}.items():
    try:
        sh.make_mesh(**kw)
    except ConfigError as e:
        errors[name] = str(e)
out["mesh_errors"] = errors

# ---- a small MLP; layer sizes chosen so the rules split some leaves and replicate others
D_IN, D_H, D_OUT, BATCH, STEPS = 16, 64, 3, 16, 5


def init_params(rng):
    k0, k1, k2 = jax.random.split(rng, 3)
    dense = lambda k, i, o: {
        "kernel": jax.random.normal(k, (i, o)) / np.sqrt(i),  # noqa: E731
        "bias": jnp.full((o,), 0.1),
    }
    return {"dense_0": dense(k0, D_IN, D_H), "dense_1": dense(k1, D_H, D_H), "out": dense(k2, D_H, D_OUT)}


tx = optax.adamw(1e-2, weight_decay=1e-2)


def init_state(rng):
    params = init_params(rng)
    return {"params": params, "opt_state": tx.init(params), "step": jnp.zeros((), jnp.int32)}


def loss_fn(params, batch):
    h = batch["x"]
    for name in ("dense_0", "dense_1"):
        h = jnp.tanh(h @ params[name]["kernel"] + params[name]["bias"])
        h = sh.constrain(h, ("batch", "mlp"))
    y = h @ params["out"]["kernel"] + params["out"]["bias"]
    return jnp.mean((y - batch["y"]) ** 2)


def train_step(state, batch):
    loss, grads = jax.value_and_grad(loss_fn)(state["params"], batch)
    updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
    params = optax.apply_updates(state["params"], updates)
    return {"params": params, "opt_state": opt_state, "step": state["step"] + 1}, {"loss": loss}


data_rng = np.random.default_rng(0)
batches = [
    {
        "x": data_rng.normal(size=(BATCH, D_IN)).astype(np.float32),
        "y": data_rng.normal(size=(BATCH, D_OUT)).astype(np.float32),
    }
    for _ in range(STEPS)
]
rng = jax.random.key(0)

# one device, no mesh (constrain is a no-op)
dev0 = jax.devices()[0]
state = jax.device_put(init_state(rng), dev0)
single_step = jax.jit(train_step, donate_argnums=(0,))
single_losses = []
for b in batches:
    state, m = single_step(state, jax.device_put(b, dev0))
    single_losses.append(float(m["loss"]))
single_params = jax.device_get(state["params"])

# 2 x 4 mesh: state created sharded, batch split over (data, fsdp)
mesh = sh.make_mesh(data=2, fsdp=4)
state, shardings = sh.init_sharded(init_state, rng, mesh=mesh, min_size_mb=0)
out["init_placed"] = all(
    x.sharding.is_equivalent_to(s, x.ndim) for x, s in zip(jax.tree.leaves(state), jax.tree.leaves(shardings))
)
out["init_specs"] = {sh.path_str(p): list(x.sharding.spec) for p, x in jax.tree_util.tree_flatten_with_path(state)[0]}
bsh = sh.batch_sharding(mesh)
out["batch_spec"] = list(bsh.spec)
step = sh.jit_train_step(train_step, shardings, bsh, mesh)
hlo = step.lower(state, jax.device_put(batches[0], bsh)).as_text()
out["has_constraint"] = "sdy.sharding_constraint" in hlo or "@Sharding" in hlo  # Shardy / GSPMD
mesh_losses = []
for b in batches:
    state, m = step(state, jax.device_put(b, bsh))
    mesh_losses.append(float(m["loss"]))
out["single_losses"], out["mesh_losses"] = single_losses, mesh_losses
out["final_specs"] = {
    sh.path_str(p): list(x.sharding.spec) for p, x in jax.tree_util.tree_flatten_with_path(state["params"])[0]
}
k = state["params"]["dense_1"]["kernel"]
out["dense_1_shard_shapes"] = sorted({tuple(s.data.shape) for s in k.addressable_shards})
out["dense_1_bytes_per_device"] = sh.bytes_per_device(k, shardings["params"]["dense_1"]["kernel"])
out["max_param_diff"] = max(
    float(np.max(np.abs(np.asarray(a) - b)))
    for a, b in zip(jax.tree.leaves(jax.device_get(state["params"])), jax.tree.leaves(single_params))
)
out["step"] = int(state["step"])

with open(sys.argv[1], "w") as f:
    json.dump(out, f)
