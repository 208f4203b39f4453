"""mint_jax/sharding.py: meshes, parameter rules, logical constraints, sharded init and steps.

Rules and byte counts are checked in this process on shapes alone (axis sizes instead of a mesh, so
the real 3.35B-parameter π0.5 tree needs no devices); everything that needs 8 devices runs once in
tests/sharding_worker.py with 8 fake CPU devices (XLA_FLAGS must be set before jax starts).
"""

import json
import math
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P

from mint_jax import sharding as sh
from mint_jax.errors import ConfigError
from tests.fixtures import REPO_ROOT, fixture_path, xla_flags

FSDP8 = {"data": 1, "fsdp": 8}


def _real_pi05_tree():
    """The real π0.5 parameter tree as nested dicts of ShapeDtypeStruct (no memory)."""
    paths = json.loads(fixture_path("openpi_pi05_tiny", "param_tree_real_pi05.json").read_text())
    tree = {}
    for path, leaf in paths.items():
        *parents, name = path.split("/")
        node = tree
        for p in parents:
            node = node.setdefault(p, {})
        node[name] = jax.ShapeDtypeStruct(tuple(leaf["shape"]), np.dtype(leaf["dtype"]))
    return tree, paths


def _flat_specs(specs):
    return {
        sh.path_str(p): s for p, s in jax.tree_util.tree_flatten_with_path(specs, is_leaf=lambda s: isinstance(s, P))[0]
    }


# ------------------------------------------------------------------------------ this process


def test_make_mesh_one_device_and_errors():
    devs = jax.devices()[:1]
    mesh = sh.make_mesh(devices=devs)
    assert mesh.axis_names == ("data", "fsdp") and dict(mesh.shape) == {"data": 1, "fsdp": 1}
    with pytest.raises(ConfigError, match=r"2 x 1 = 2 does not equal the 1 devices"):
        sh.make_mesh(data=2, devices=devs)
    with pytest.raises(ConfigError, match=r"fsdp=2 does not divide the 1 devices"):
        sh.make_mesh(fsdp=2, devices=devs)
    with pytest.raises(ConfigError, match=r"fsdp=0 must be >= 1"):
        sh.make_mesh(fsdp=0, devices=devs)
    with pytest.raises(ConfigError, match="only one of"):
        sh.make_mesh(-1, -1, devices=devs)


def test_real_pi05_specs_and_bytes_per_device():
    tree, paths = _real_pi05_tree()
    specs = _flat_specs(sh.param_specs(tree, FSDP8))
    assert set(specs) == set(paths)
    expect = {  # big weights: split along their largest fsdp-divisible axis, not the layer axis
        "PaliGemma/llm/embedder/input_embedding": P("fsdp", None),  # (257152, 2048)
        "PaliGemma/llm/layers/mlp/gating_einsum": P(None, None, None, "fsdp"),  # (18, 2, 2048, 16384)
        "PaliGemma/llm/layers/attn/q_einsum/w": P(None, None, "fsdp", None),  # (18, 8, 2048, 256)
        "PaliGemma/llm/layers/attn/kv_einsum_1/w": P(None, None, None, "fsdp", None),  # (18, 2, 1, 1024, 256)
        "PaliGemma/img/Transformer/encoderblock/MlpBlock_0/Dense_0/kernel": P(None, None, "fsdp"),
        "PaliGemma/img/Transformer/encoderblock/MultiHeadDotProductAttention_0/key/kernel": P(
            None, "fsdp", None, None
        ),  # (27, 1152, 16, 72)
    }
    for path, spec in expect.items():
        assert specs[path] == spec, (path, specs[path])
    for path, leaf in paths.items():
        nbytes = math.prod(leaf["shape"]) * 4
        if path.endswith(("bias", "scale")):
            assert specs[path] == P(), path  # norms and biases: replicated
        if nbytes >= 4 * 2**20:
            assert "fsdp" in tuple(specs[path]), (path, leaf["shape"])  # every large leaf found an axis
        else:
            assert specs[path] == P(), path

    total = sh.tree_bytes(tree)
    assert total == 3_353_433_872 * 4
    per_dev = sh.bytes_per_device(tree, sh.param_specs(tree, FSDP8), FSDP8)
    assert per_dev == pytest.approx(total / 8, rel=0.02)
    # the whole train state: AdamW's mu / nu mirror the params and get the same layout
    import optax

    state = {
        "params": tree,
        "opt_state": jax.eval_shape(optax.adamw(1e-4).init, tree),
        "step": jax.ShapeDtypeStruct((), jnp.int32),
    }
    state_specs = sh.param_specs(state, FSDP8)
    assert _flat_specs(state_specs)["opt_state/0/mu/PaliGemma/llm/layers/mlp/linear"] == P(None, "fsdp", None)
    assert sh.tree_bytes(state) == pytest.approx(3 * total, rel=1e-6)
    assert sh.bytes_per_device(state, state_specs, FSDP8) == pytest.approx(3 * total / 8, rel=0.02)
    # no fsdp axis -> nothing split
    assert set(_flat_specs(sh.param_specs(tree, {"data": 8, "fsdp": 1})).values()) == {P()}


def test_rules_scanned_axis_and_thresholds():
    s = lambda *shape: jax.ShapeDtypeStruct(shape, np.float32)  # noqa: E731
    tree = {
        "layers": {"w": s(64, 8), "only_layer_axis": s(16, 3)},
        "head": {"w": s(64, 8)},
        "odd": s(1001, 999),
        "small": s(64, 8),
    }
    specs = _flat_specs(sh.param_specs(tree, FSDP8, min_size_mb=0))
    assert specs["layers/w"] == P(None, "fsdp")  # scanned: the layer axis only as a last resort
    assert specs["layers/only_layer_axis"] == P("fsdp", None)
    assert specs["head/w"] == P("fsdp", None)  # not scanned: simply the largest axis
    assert specs["odd"] == P()  # no axis divisible by 8
    big = _flat_specs(sh.param_specs(tree, FSDP8))  # default 4 MiB threshold
    assert big["head/w"] == P() and big["small"] == P()
    ruled = _flat_specs(
        sh.param_specs(tree, FSDP8, min_size_mb=0, rules=[(r"^head/", P(None, "fsdp")), (r"small$", None)])
    )
    assert ruled["head/w"] == P(None, "fsdp") and ruled["small"] == P() and ruled["layers/w"] == P(None, "fsdp")
    with pytest.raises(ConfigError, match=r"'odd'.*size 1001"):
        sh.param_specs(tree, FSDP8, rules=[("odd", P("fsdp"))])
    with pytest.raises(ConfigError, match=r"mesh axis 'model'"):
        sh.param_specs(tree, FSDP8, rules=[("odd", P("model"))])


def test_constrain_is_a_noop_without_mesh():
    x = jnp.ones((4, 3))
    assert sh.current_mesh() is None
    assert sh.constrain(x, ("batch", "embed")) is x
    y = jax.jit(lambda a: sh.constrain(a * 2, ("batch", "embed")))(x)
    np.testing.assert_array_equal(y, 2 * x)
    mesh = sh.make_mesh(devices=jax.devices()[:1])
    with sh.use_mesh(mesh):
        assert sh.current_mesh() is mesh
        assert sh.logical_spec(("batch", "seq", "embed"), mesh) == P(("data", "fsdp"), None, None)
        with pytest.raises(ConfigError, match="unknown logical axis 'width'"):
            sh.constrain(x, ("batch", "width"))
        with pytest.raises(ConfigError, match=r"\(4, 3\)"):
            sh.constrain(x, ("batch",))
        np.testing.assert_array_equal(jax.jit(lambda a: sh.constrain(a, ("batch", "embed")))(x), x)
    assert sh.current_mesh() is None


# ------------------------------------------------------------------------------ 8 fake devices


@pytest.fixture(scope="module")
def worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding") / "out.json"
    env = {
        **os.environ,
        "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=8"),
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": str(REPO_ROOT),
    }
    r = subprocess.run(
        [sys.executable, str(REPO_ROOT / "tests" / "sharding_worker.py"), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    return json.loads(out.read_text())


def test_meshes_on_8_devices(worker):
    assert worker["devices"] == 8
    assert worker["mesh_default"] == {"data": 8, "fsdp": 1}
    assert worker["mesh_fsdp4"] == worker["mesh_fsdp_rest"] == {"data": 2, "fsdp": 4}
    assert worker["mesh_devices"] == list(range(8))  # jax.devices() order: one row per fsdp group
    assert "fsdp=3 does not divide the 8 devices" in worker["mesh_errors"]["fsdp3"]
    assert "4 x 4 = 16 does not equal the 8 devices" in worker["mesh_errors"]["4x4"]


def test_init_sharded_places_state(worker):
    assert worker["init_placed"]
    specs = worker["init_specs"]
    assert specs["params/dense_0/kernel"] == [None, "fsdp"]  # (16, 64)
    assert specs["params/dense_1/kernel"] == ["fsdp", None]  # (64, 64): ties -> first axis
    assert specs["params/out/kernel"] == ["fsdp", None]  # (64, 3)
    assert specs["params/out/bias"] == []  # (3,): no axis divides 4
    assert specs["opt_state/0/mu/dense_0/kernel"] == [None, "fsdp"]
    assert specs["opt_state/0/nu/dense_1/bias"] == ["fsdp"]
    assert specs["opt_state/0/count"] == [] and specs["step"] == []
    assert worker["batch_spec"] == [["data", "fsdp"]]


def test_mesh_training_matches_single_device(worker):
    np.testing.assert_allclose(worker["mesh_losses"], worker["single_losses"], rtol=1e-5)
    assert worker["single_losses"][-1] < worker["single_losses"][0]
    assert worker["max_param_diff"] < 1e-5
    assert worker["step"] == 5
    assert worker["has_constraint"]  # the model's constrain() calls reached the compiled step
    assert worker["final_specs"]["dense_1/kernel"] == ["fsdp", None]  # still sharded after steps
    assert worker["dense_1_shard_shapes"] == [[16, 64]]
    assert worker["dense_1_bytes_per_device"] == 16 * 64 * 4
