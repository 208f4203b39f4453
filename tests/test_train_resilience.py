"""Training survives SIGTERM (finish the step, checkpoint, exit 0, `--resume` continues) and never applies a
non-finite update (stop with a message naming the last checkpoint, or skip when configured)."""

import json
import os
import signal
import subprocess
import sys
import time

import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.train.common import TrainError, check_finite, keep_if_finite
from mint_jax.train.config import OptimConfig
from tests.fixtures import REPO_ROOT, fixtures_root, rlds_path


def _mint(*args):
    return [sys.executable, "-c", "import sys; from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def test_sigterm_checkpoints_and_resume_continues(tmp_path):
    rlds_path("libero_10_no_noops")
    root, wd = str(fixtures_root() / "rlds"), tmp_path / "run"
    args = ["train", "tokenizer", "--config", "sdat_dummy", "--workdir", str(wd), "--data-root", root,
            "--log-every", "1", "--checkpoint-every", "100000", "--no-progress"]
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    p = subprocess.Popen(_mint(*args, "--steps", "100000"), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, env=env, cwd=REPO_ROOT)
    metrics = wd / "metrics.jsonl"
    deadline = time.time() + 400
    while time.time() < deadline and p.poll() is None:
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 3:
            break
        time.sleep(0.5)
    assert p.poll() is None, p.stdout.read()[-3000:]
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=300)
    assert p.returncode == 0, out[-3000:]
    assert "SIGTERM received" in out and "stopped at step" in out
    stopped = int(out.split("stopped at step ")[1].split()[0])
    steps = sorted(int(d.name) for d in (wd / "checkpoints").iterdir() if d.name.isdigit())
    assert steps == [stopped] and stopped >= 3
    r = subprocess.run(_mint(*args, "--steps", str(stopped + 2), "--resume"), capture_output=True, text=True,
                       env=env, cwd=REPO_ROOT, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    recs = [json.loads(x)["step"] for x in metrics.read_text().splitlines()]
    assert recs[-2:] == [stopped + 1, stopped + 2]


def test_nonfinite_update_is_dropped():
    old = {"step": jnp.int32(4), "rng": jnp.uint32(1), "params": {"w": jnp.ones(3)}, "opt_state": (jnp.zeros(3),)}
    new = {"step": jnp.int32(5), "rng": jnp.uint32(2), "params": {"w": jnp.full(3, jnp.nan)},
           "opt_state": (jnp.full(3, jnp.inf),)}
    kept, bad = keep_if_finite(old, new, jnp.float32(jnp.nan), jnp.float32(1.0))
    assert float(bad) == 1.0 and int(kept["step"]) == 5 and int(kept["rng"]) == 2
    np.testing.assert_array_equal(kept["params"]["w"], 1.0)
    np.testing.assert_array_equal(kept["opt_state"][0], 0.0)
    good, ok = keep_if_finite(old, {**new, "params": {"w": jnp.full(3, 2.0)}, "opt_state": (jnp.ones(3),)},
                              jnp.float32(0.5), jnp.float32(1.0))
    assert float(ok) == 0.0
    np.testing.assert_array_equal(good["params"]["w"], 2.0)
    _, bad_grad = keep_if_finite(old, new, jnp.float32(0.5), jnp.float32(jnp.inf))
    assert float(bad_grad) == 1.0


def test_nonfinite_stop_or_skip(capsys):
    check_finite({"total": 1.0, "nonfinite": 0.0}, 10, "stop", 5)  # nothing dropped: no-op
    with pytest.raises(TrainError, match=r"steps up to 20 .*The last checkpoint is step 10\. Lower the learning"):
        check_finite({"total": float("nan"), "nonfinite": 0.5}, 20, "stop", 10)
    check_finite({"total": float("nan"), "nonfinite": 0.25}, 20, "skip", 10)
    assert "25% of the steps before 20" in capsys.readouterr().out
    with pytest.raises(Exception, match="on_nonfinite='halt' is not 'stop' or 'skip'"):
        OptimConfig(on_nonfinite="halt")
