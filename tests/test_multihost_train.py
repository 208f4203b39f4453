"""Multi-process training: 2 jax.distributed processes x 4 fake CPU devices (started by `launch/local.sh`)
train `sdat_dummy` (data parallel) and `mint4b_dummy` (FSDP, mesh data 2 x fsdp 4: one fsdp group per
process) with the same per-step losses as 1 process x 8 devices on the same mesh (fixed data streams: the
same global batches), and only process 0 writes the workdir's logs. On 1 process the FSDP run's losses also equal
the data-parallel run's (`--fsdp 1`: mesh data 8, every leaf replicated). The FSDP run is also preempted: SIGTERM
to process 1 alone stops *both* processes at one common step with a checkpoint (JAX's preemption service),
and `--resume` on 2 processes continues to the same losses as the uninterrupted run. Its state is sharded:
every FSDP checkpoint (1 process; 2 processes before the preemption, from the fresh init, and at the end, from
the restored state) records the 39 leaves of tests/fsdp_layout.py split over `fsdp` along their table axes,
written in chunks that each lie within one shard, and the other 102 replicated."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from mint_jax.train.lifecycle import SIGNAL_AT_STEP
from tests import fsdp_layout as fl
from tests.fixtures import REPO_ROOT, fixtures_root, rlds_path, xla_flags

pytestmark = pytest.mark.multiprocess
MAIN = "import sys; from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))"


def _losses(wd):
    return [json.loads(x)["total"] for x in (wd / "metrics.jsonl").read_text().splitlines()]


ENV = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}


def _one(args, wd):
    """1 process x 8 fake devices -> its stdout."""
    r = subprocess.run(
        [sys.executable, "-c", MAIN, *args, "--workdir", str(wd)],
        capture_output=True,
        text=True,
        env={**ENV, "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=8"), "JAX_PLATFORMS": "cpu"},
        cwd=REPO_ROOT,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return r.stdout


def _two(args, wd, logs, signal_at=None):
    """2 processes x 4 fake devices through launch/local.sh (a Popen; logs per process in `logs`); `signal_at`:
    the trainers' test hook `$MINT_TEST_SIGNAL_AT_STEP` (train/lifecycle.py)."""
    return subprocess.Popen(
        [
            "bash",
            str(REPO_ROOT / "launch" / "local.sh"),
            "--num-processes",
            "2",
            "--devices-per-process",
            "4",
            "--log-dir",
            str(logs),
            "--",
            sys.executable,
            "-c",
            MAIN,
            *args,
            "--workdir",
            str(wd),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=REPO_ROOT,
        env={**ENV, SIGNAL_AT_STEP: signal_at} if signal_at else ENV,
    )


def _logs(logs):
    return ["" if not p.exists() else p.read_text() for p in (logs / "process_0.log", logs / "process_1.log")]


def _wait(p, logs, what="run"):
    assert p.wait(timeout=900) == 0, f"the 2-process {what} failed:\n" + "\n".join(x[-2000:] for x in _logs(logs))


def _one_vs_two(tmp_path, args):
    one, two, logs = tmp_path / "one", tmp_path / "two", tmp_path / "logs"
    one_out = _one(args, one)
    _wait(_two(args, two, logs), logs)
    a, b = _losses(one), _losses(two)
    assert len(a) == len(b) > 1
    np.testing.assert_allclose(b, a, rtol=1e-5)
    return one, two, one_out, "".join(x[-2000:] for x in _logs(logs))


@pytest.fixture(scope="module")
def root():
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


def test_sdat_dummy_two_processes_match_one(tmp_path, root):
    _, two, _, _ = _one_vs_two(
        tmp_path,
        [
            "train",
            "tokenizer",
            "--config",
            "sdat_dummy",
            "--data-root",
            root,
            "--steps",
            "3",
            "--log-every",
            "1",
            "--data-streams",
            "2",
            "--no-progress",
        ],
    )
    assert sorted(p.name for p in (two / "checkpoints").iterdir() if p.name.isdigit()) == ["3"]
    assert sorted(p.name for p in (two / "data_state" / "3").iterdir()) == ["process_0", "process_1"]


def test_mint4b_dummy_fsdp_two_processes_match_one_through_preemption(tmp_path, root):
    from tests.fixtures import untrained_tokenizer

    steps = 8  # each 2-process step exchanges the FSDP shards over gloo: ~15 s on 2 cores
    tok = untrained_tokenizer(tmp_path / "sdat", root)
    args = [
        "train",
        "policy",
        "--config",
        "mint4b_dummy",
        "--tokenizer",
        str(tok),
        "--data-root",
        root,
        "--batch-size",
        "8",
        "--steps",
        str(steps),
        "--checkpoint-every",
        "100",
        "--log-every",
        "1",
        "--data-streams",
        "2",
        "--fsdp",
        "4",
        "--no-progress",
    ]
    one, two, logs, dp = tmp_path / "one", tmp_path / "two", tmp_path / "logs", tmp_path / "dp"
    one_out = _one(args, one)
    dp_out = _one([*args[:-3], "--fsdp", "1", "--no-progress"], dp)  # data parallel: nothing split
    assert args[-3:] == ["--fsdp", "4", "--no-progress"] and "FSDP mesh" not in dp_out
    np.testing.assert_allclose(_losses(dp), _losses(one), rtol=1e-5)
    state, params = (fl.saved_layout(dp / "checkpoints" / str(steps) / item) for item in ("train_state", "params"))
    assert len(state) == fl.STATE_LEAVES and fl.sharded(state) == fl.sharded(params) == {}
    assert {tuple(leaf.mesh.items()) for leaf in state.values()} == {(("data", 8),)}
    # process 1 alone sends itself SIGTERM after step 2 (the test hook): the notice must reach process 0 too
    _wait(_two(args, two, logs, signal_at="2:SIGTERM:1"), logs, "preempted run")
    first = _logs(logs)
    stops = [
        [int(x.split("stops at step ")[1].split()[0]) for x in log.splitlines() if "stops at step" in x]
        for log in first
    ]
    assert len(stops[0]) == len(stops[1]) == 1 and stops[0] == stops[1], first
    stop = stops[0][0]
    assert 2 <= stop < steps, f"stopped at {stop}: the run should end early, not before the signal"
    assert sorted(int(d.name) for d in (two / "checkpoints").iterdir() if d.name.isdigit()) == [stop]
    _check_sharded(two / "checkpoints" / str(stop))  # saved by 2 processes from the fresh sharded init
    assert len(_losses(two)) == stop
    _wait(_two([*args, "--resume"], two, tmp_path / "logs_resume"), tmp_path / "logs_resume", "resume")
    a, b = _losses(one), _losses(two)
    assert len(a) == len(b) == steps
    np.testing.assert_allclose(b, a, rtol=1e-5)
    for out in (one_out, *first):
        assert "FSDP mesh {'data': 2, 'fsdp': 4}" in out, out[-2000:]
    for wd in (one, two):  # two: saved by 2 processes from the state restored at `stop` and trained on
        _check_sharded(wd / "checkpoints" / str(steps))


def _check_sharded(step_dir):
    mesh = {"data": 2, "fsdp": 4}
    assert len(fl.check_dummy_layout(fl.saved_layout(step_dir / "train_state"), mesh)) == 39
    assert len(fl.check_dummy_layout(fl.saved_layout(step_dir / "params"), mesh, state=False)) == 13
