"""A sharded train state saved by 2 `jax.distributed` processes and restored exactly, by 2 processes and by 1.

tests/sharded_checkpoint_worker.py builds a tiny state (6 params of which 3 are split, their EMA copy and AdamW
moments, step, rng: 12 of 27 leaves split), places it on a (data 1, fsdp 8) mesh of 2 processes x 4 CPU devices, so
each process holds and writes half of every split leaf's shards, saves it with the trainer's `save_train_state` and
restores it with `restore_train_state` + `host_to_global` (the --resume path); then 1 process with 8 devices
restores the same checkpoint. No model, no training step: the checkpoint functions are called directly.
"""

import json
import os
import socket
import subprocess
import sys

import jax
import pytest

from mint_jax import sharding as sh
from tests import fsdp_layout as fl
from tests import sharded_checkpoint_worker as w
from tests.fixtures import REPO_ROOT, xla_flags

pytestmark = pytest.mark.multiprocess
WORKER = REPO_ROOT / "tests" / "sharded_checkpoint_worker.py"
SPLIT = 12  # 3 split params x (params, ema_params, mu, nu)
LEAVES = 27  # 6 params x (params, ema_params, mu, nu), the AdamW count, step, rng


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(workdir, role: str, nproc: int, devices: int) -> list[dict]:
    port = _free_port()
    env = {
        **os.environ,
        "XLA_FLAGS": xla_flags(f"--xla_force_host_platform_device_count={devices}"),
        "JAX_PLATFORMS": "cpu",
        "CUDA_VISIBLE_DEVICES": "",
        "PYTHONPATH": str(REPO_ROOT),
    }
    outs = [workdir / f"{role}_{nproc}_{pid}.json" for pid in range(nproc)]
    procs = [
        subprocess.Popen(
            [sys.executable, str(WORKER), role, str(pid), str(nproc), str(port), str(workdir), str(out)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for pid, out in enumerate(outs)
    ]
    for p in procs:
        try:
            log, _ = p.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail(f"a {role} process hung")
        assert p.returncode == 0, log[-4000:]
    return [json.loads(o.read_text()) for o in outs]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    wd = tmp_path_factory.mktemp("sharded_ckpt")
    two = _run(wd, "save", nproc=2, devices=4)
    one = _run(wd, "restore", nproc=1, devices=8)
    return wd, two, one[0]


def _check_layout(layout: dict):
    assert len(layout) == LEAVES
    for path, leaf in layout.items():
        assert leaf["mesh"] == w.MESH, (path, leaf)
        assert leaf["spec"] == w.expected_spec(path), (path, leaf["spec"])
    assert sum(1 for leaf in layout.values() if leaf["spec"]) == SPLIT


def test_layout_is_planned_as_the_table():
    """The hand-written table against sharding.py's rule at the worker's threshold; at 4 MiB nothing would split."""

    def flat(specs):
        is_spec = lambda s: isinstance(s, sh.PartitionSpec)
        return {sh.path_str(p): fl._spec(s) for p, s in jax.tree_util.tree_leaves_with_path(specs, is_leaf=is_spec)}

    host = w.host_state()
    planned = flat(sh.param_specs(host, w.MESH, min_size_mb=w.MIN_SIZE_MB))
    assert len(planned) == LEAVES
    assert {p: list(s) for p, s in planned.items()} == {p: w.expected_spec(p) for p in planned}
    assert not any(flat(sh.param_specs(host, w.MESH)).values())


def test_two_processes_save_a_sharded_state(runs):
    wd, two, _ = runs
    ranges = []
    for rec in two:
        assert (rec["process_count"], rec["devices"], rec["local_devices"]) == (2, 8, 4)
        assert rec["saved_step"] == w.STEP and rec["saved_shards_match"]
        _check_layout(rec["saved_layout"])
        ranges.append(rec["local_shards"])
    for path, leaf in two[0]["saved_layout"].items():
        if leaf["spec"]:  # split: each process holds 4 distinct eighths, the two halves disjoint and complete
            a, b = ranges[0][path], ranges[1][path]
            assert len(a) == len(b) == 4 and not {str(r) for r in a} & {str(r) for r in b}, path
            axis = len(leaf["spec"]) - 1
            starts = sorted(r[axis][0] for r in a + b)
            step = starts[1] - starts[0]
            assert starts == [i * step for i in range(8)], (path, starts)
        else:  # replicated: both hold the whole leaf
            assert len(ranges[0][path]) == len(ranges[1][path]) == 1
    # on disk: the layout recorded per leaf, chunks of one shard, and data written by each process
    item = wd / "checkpoints" / str(w.STEP) / "train_state"
    saved = fl.saved_layout(item)
    state_paths = {p for p in two[0]["saved_layout"] if not p.startswith("ema_params/")}
    assert set(saved) == state_paths
    for path, leaf in saved.items():
        assert leaf.mesh == w.MESH and list(leaf.spec) == w.expected_spec(path), (path, leaf)
        if leaf.spec:  # the chunks written lie within one shard (here exactly one: a shard has no replica)
            shard = tuple(d // 8 if i == len(leaf.spec) - 1 else d for i, d in enumerate(leaf.shape))
            assert leaf.chunk == shard, (path, leaf.chunk)
    for pid in range(2):
        assert any((item / f"ocdbt.process_{pid}").rglob("*")), f"process {pid} wrote nothing"


def test_two_processes_restore_bit_identical_and_sharded(runs):
    _, two, _ = runs
    for rec in two:
        assert rec["restored_step"] == w.STEP and rec["restored_treedef_equal"]
        assert all(rec["restored_equal"].values()) and len(rec["restored_equal"]) == LEAVES, rec["restored_equal"]
        assert rec["digest_restored"] == rec["digest_saved"] == w.digest(w.host_state())
        assert rec["restored_layout"] == rec["saved_layout"] and rec["restored_shards_match"]


def test_one_process_restores_the_two_process_checkpoint(runs):
    _, two, one = runs
    assert (one["process_count"], one["devices"], one["local_devices"]) == (1, 8, 8)
    assert one["restored_step"] == w.STEP and one["restored_treedef_equal"]
    assert all(one["restored_equal"].values()) and len(one["restored_equal"]) == LEAVES
    assert one["digest_restored"] == two[0]["digest_saved"]
    assert one["restored_layout"] == two[0]["saved_layout"] and one["restored_shards_match"]
    _check_layout(one["restored_layout"])
