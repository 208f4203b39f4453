"""Exact resume: a run killed with SIGKILL at (seeded) random steps and resumed each time ends with the same
parameters, bit for bit, as the uninterrupted run (train state, rng and the data position all restored). The
kill comes from the trainer's test hook (`$MINT_TEST_SIGNAL_AT_STEP`, `train/lifecycle.py`) right after
the step, so each run dies at exactly the step drawn (a checkpoint step's save may still be in flight)."""

import json
import os
import random
import signal
import subprocess
import sys

import jax
import numpy as np
import pytest

from mint_jax.train.lifecycle import SIGNAL_AT_STEP
from tests.fixtures import REPO_ROOT, fixtures_root, rlds_path

STEPS, EVERY = 12, 3


def _mint(*args):
    return [sys.executable, "-c", "import sys; from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))", *args]


ENV = {k: v for k, v in {**os.environ, "CUDA_VISIBLE_DEVICES": ""}.items() if k != SIGNAL_AT_STEP}


def _last_step(wd):
    m = wd / "metrics.jsonl"
    if not m.exists():
        return 0
    lines = m.read_text().splitlines()
    return json.loads(lines[-1])["step"] if lines else 0


def _run_killed(base, wd, kills):
    """Start, SIGKILL at each step in `kills` (the process kills itself there), resume; finally run to the end."""
    for i, at in enumerate(kills):
        r = subprocess.run(
            _mint(*base, *(["--resume"] if i else [])),
            capture_output=True,
            text=True,
            env={**ENV, SIGNAL_AT_STEP: f"{at}:SIGKILL"},
            cwd=REPO_ROOT,
            timeout=600,
        )
        assert r.returncode == -signal.SIGKILL, r.stdout[-2000:] + r.stderr[-2000:]
        assert _last_step(wd) == at
    r = subprocess.run(_mint(*base, "--resume"), capture_output=True, text=True, env=ENV, cwd=REPO_ROOT, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "no saved data position" not in r.stdout


def _params(wd, step):
    import orbax.checkpoint as ocp

    with ocp.PyTreeCheckpointer() as c:
        return c.restore(str(wd / "checkpoints" / str(step) / "params"))


def _compare(a, b):
    pa, pb = _params(a, STEPS), _params(b, STEPS)
    la, lb = jax.tree_util.tree_flatten_with_path(pa)[0], jax.tree_util.tree_flatten_with_path(pb)[0]
    assert [k for k, _ in la] == [k for k, _ in lb]
    for (k, x), (_, y) in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=jax.tree_util.keystr(k))


def _kills(seed):
    rng = random.Random(seed)
    first = rng.randint(EVERY + 1, 2 * EVERY + 1)
    return [first, rng.randint(first + 1, STEPS - 1)]


@pytest.fixture(scope="module")
def root():
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


def test_sdat_dummy_killed_and_resumed_is_bit_exact(tmp_path, root):
    common = [
        "train",
        "tokenizer",
        "--config",
        "sdat_dummy",
        "--data-root",
        root,
        "--steps",
        str(STEPS),
        "--checkpoint-every",
        str(EVERY),
        "--log-every",
        "1",
        "--no-progress",
    ]
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        subprocess.run(
            _mint(*common, "--workdir", str(a)), env=ENV, cwd=REPO_ROOT, capture_output=True, timeout=600
        ).returncode
        == 0
    )
    _run_killed([*common, "--workdir", str(b)], b, _kills(0))
    _compare(a, b)


def test_mint30m_dummy_killed_and_resumed_is_bit_exact(tmp_path, root):
    from tests.fixtures import untrained_tokenizer

    tok = untrained_tokenizer(tmp_path / "sdat", root)
    common = [
        "train",
        "policy",
        "--config",
        "mint30m_dummy",
        "--tokenizer",
        str(tok),
        "--data-root",
        root,
        "--batch-size",
        "4",
        "--steps",
        str(STEPS),
        "--checkpoint-every",
        str(EVERY),
        "--log-every",
        "1",
        "--no-progress",
    ]
    a, b = tmp_path / "a", tmp_path / "b"
    assert (
        subprocess.run(
            _mint(*common, "--workdir", str(a)), env=ENV, cwd=REPO_ROOT, capture_output=True, timeout=600
        ).returncode
        == 0
    )
    _run_killed([*common, "--workdir", str(b)], b, _kills(1))
    _compare(a, b)
