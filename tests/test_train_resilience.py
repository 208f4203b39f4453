"""Training survives SIGTERM (finish the step, checkpoint, exit 0, `--resume` continues) and Ctrl-C (checkpoint
the last finished step, exit 130), and never applies a non-finite update (stop with a message naming the last
checkpoint, or skip when configured). The signals come from the trainer's test hook
(`$MINT_TEST_SIGNAL_AT_STEP`, `train/lifecycle.py`): the run stops at an exact step every time."""

import json
import os
import signal
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.train.common import TrainError, check_finite, keep_if_finite, run_loop
from mint_jax.train.config import OptimConfig
from mint_jax.train.lifecycle import SIGNAL_AT_STEP, signal_at_step
from tests.fixtures import REPO_ROOT, fixtures_root, rlds_path

# `mint` as a shell starts it: SIGINT raises KeyboardInterrupt (a job started in the background of a
# non-interactive shell would otherwise inherit SIGINT ignored)
MAIN = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))"
)
STOP = 3


def _mint(*args):
    return [sys.executable, "-c", MAIN, *args]


def _tokenizer_args(wd):
    rlds_path("libero_10_no_noops")
    return [
        "train",
        "tokenizer",
        "--config",
        "sdat_dummy",
        "--workdir",
        str(wd),
        "--data-root",
        str(fixtures_root() / "rlds"),
        "--log-every",
        "1",
        "--checkpoint-every",
        "100000",
        "--eval-chunks",
        "0",
        "--no-progress",
    ]


def _run(args, signal_at=None, timeout=600):
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    env.pop(SIGNAL_AT_STEP, None)
    if signal_at:
        env[SIGNAL_AT_STEP] = signal_at
    r = subprocess.run(_mint(*args), capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=timeout)
    return r.returncode, r.stdout + r.stderr


def _checkpoints(wd):
    return sorted(int(d.name) for d in (wd / "checkpoints").iterdir() if d.name.isdigit())


def _logged(wd):
    return [json.loads(x)["step"] for x in (wd / "metrics.jsonl").read_text().splitlines()]


def test_sigterm_checkpoints_and_resume_continues(tmp_path):
    wd = tmp_path / "run"
    args = _tokenizer_args(wd)
    rc, out = _run([*args, "--steps", "100000"], signal_at=f"{STOP}:SIGTERM")
    assert rc == 0, out[-3000:]
    assert "SIGTERM received" in out and f"mint: stopped at step {STOP} (checkpoint written)" in out, out[-3000:]
    assert _checkpoints(wd) == [STOP] and _logged(wd) == list(range(1, STOP + 1))
    rc, out = _run([*args, "--steps", str(STOP + 2), "--resume"])
    assert rc == 0, out[-3000:]
    assert f"from step {STOP}" in out
    assert _logged(wd) == list(range(1, STOP + 3))


@pytest.mark.slow  # a whole `mint` process; the loop's Ctrl-C path is checked in this process below
def test_ctrl_c_exits_130_and_keeps_the_checkpoint(tmp_path):
    """A real SIGINT to the `mint` process between two periodic checkpoints: the last finished step is
    checkpointed (with its data position), and the process exits 130."""
    from mint_jax.tokenizer.checkpoint import load_tokenizer

    wd = tmp_path / "run"
    rc, out = _run([*_tokenizer_args(wd), "--steps", "100000"], signal_at=f"{STOP}:SIGINT")
    assert rc == 130, out[-3000:]
    assert f"mint: interrupted at step {STOP}; saving a checkpoint" in out and "mint: interrupted\n" in out
    assert _checkpoints(wd) == [STOP] and _logged(wd) == list(range(1, STOP + 1))
    assert load_tokenizer(wd)[2]["source"]["step"] == STOP
    assert (wd / "data_state" / str(STOP)).is_dir()


# ------------------------------------------------------------------ the loop and the hook, in this process
class _Log:
    def step(self, step, metrics, *, batch_size):
        return None


def _loop(signal_at, saves, steps=6, checkpoint_every=4):
    def save(state, step, wait=False):
        saves.append((step, wait))
        return step

    return run_loop(
        0,
        lambda s, b: (s + 1, {}, 1),
        iter(range(100)),
        start=0,
        steps=steps,
        log=_Log(),
        checkpoint_every=checkpoint_every,
        on_nonfinite="stop",
        save=save,
        at_step_end=signal_at_step(signal_at),
    )


def test_hook_sigterm_stops_at_the_step(capsys):
    saves = []
    assert _loop("2:SIGTERM", saves) == (2, 2, None, True)
    assert saves == [(2, True)]
    assert "test hook $MINT_TEST_SIGNAL_AT_STEP: SIGTERM at step 2" in capsys.readouterr().out
    saves = []
    assert _loop("4:SIGTERM", saves) == (4, 4, None, True)  # a periodic checkpoint step: saved once
    assert saves == [(4, False)]


def test_hook_sigint_checkpoints_and_reraises():
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        saves = []
        with pytest.raises(KeyboardInterrupt):
            _loop("3:SIGINT", saves)
        assert saves == [(3, True)]
        saves = []
        with pytest.raises(KeyboardInterrupt):
            _loop("4:SIGINT", saves)  # its periodic checkpoint was just written: not again
        assert saves == [(4, False)]
    finally:
        signal.signal(signal.SIGINT, old)


def test_hook_other_process_and_bad_specs():
    assert signal_at_step(None) is None and signal_at_step("") is None
    saves = []
    assert _loop("2:SIGTERM:1", saves)[1:] == (6, None, False)  # this is process 0: no signal
    assert saves == [(4, False), (6, False)]
    for bad in ("3", "SIGTERM:3", "3:SIGNOPE", "3:SIGTERM:x", "3:SIGTERM:0:1"):
        with pytest.raises(ConfigError, match="expected STEP:SIGNAL"):
            signal_at_step(bad)


def test_nonfinite_update_is_dropped():
    old = {"step": jnp.int32(4), "rng": jnp.uint32(1), "params": {"w": jnp.ones(3)}, "opt_state": (jnp.zeros(3),)}
    new = {
        "step": jnp.int32(5),
        "rng": jnp.uint32(2),
        "params": {"w": jnp.full(3, jnp.nan)},
        "opt_state": (jnp.full(3, jnp.inf),),
    }
    kept, bad = keep_if_finite(old, new, jnp.float32(jnp.nan), jnp.float32(1.0))
    assert float(bad) == 1.0 and int(kept["step"]) == 5 and int(kept["rng"]) == 2
    np.testing.assert_array_equal(kept["params"]["w"], 1.0)
    np.testing.assert_array_equal(kept["opt_state"][0], 0.0)
    good, ok = keep_if_finite(
        old, {**new, "params": {"w": jnp.full(3, 2.0)}, "opt_state": (jnp.ones(3),)}, jnp.float32(0.5), jnp.float32(1.0)
    )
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


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_steps_donate_their_state_only_off_the_cpu(monkeypatch, backend):
    """Both trainers jit their step with the state donated on accelerators and kept on XLA:CPU (`donate_state`:
    there donation only adds copies); checked by what `prepare` asks `make_train_step` for (no compile)."""
    from mint_jax.configs.policy import get_preset as policy_preset
    from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
    from mint_jax.train import common
    from mint_jax.train import policy as tp
    from mint_jax.train import tokenizer as tt

    monkeypatch.setattr(common.jax, "default_backend", lambda: backend)
    asked = {}

    def spy(kind):
        def make(*args, donate=False, **kw):
            asked[kind] = donate
            return lambda *a: None

        return make

    monkeypatch.setattr(tt, "make_train_step", spy("tokenizer"))
    monkeypatch.setattr(tp, "make_train_step", spy("policy"))
    tcfg = tokenizer_preset("sdat_dummy")
    tt._Run(tcfg, progress=False).prepare(tt.init_train_state(tcfg, abstract=True))
    pcfg = policy_preset("mint30m_dummy").replace(eval_batch=0)
    tp._Run(pcfg, "unused", None, tcfg.sdat, {}, progress=False).prepare(tp.init_train_state(pcfg, abstract=True))
    assert asked == {"tokenizer": backend != "cpu", "policy": backend != "cpu"}
