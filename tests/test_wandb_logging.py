"""Optional W&B logging (`mint_jax/train/logging.py`): a real offline run gets the logged records and a
resumed logger continues the same run id; bad modes and a missing package are clear errors."""

import json
import re
import sys

import jax.numpy as jnp
import pytest

from mint_jax.errors import ConfigError
from mint_jax.train.logging import TrainLogger


def _run(wd, mode="offline", steps=4, start=0):
    log = TrainLogger(
        wd,
        total_steps=steps,
        start_step=start,
        log_every=2,
        progress=False,
        tensorboard=False,
        wandb=mode,
        run_name="test",
        run_config={"preset": "dummy"},
    )
    for i in range(start, steps):
        log.step(i + 1, {"total": jnp.float32(i)}, batch_size=2)
    log.close()


def test_offline_run_records_and_resume(tmp_path, monkeypatch):
    try:
        import wandb  # noqa: F401
    except ImportError as e:  # a failure, not a skip: `make test` installs it
        pytest.fail(f"wandb is not installed ({e}); the test extra has it: pip install -e '.[test]' (make test)")
    monkeypatch.setenv("WANDB_SILENT", "true")
    _run(tmp_path, steps=4)
    run_id = (tmp_path / "wandb_run_id").read_text().strip()
    [run_dir] = (tmp_path / "wandb").glob(f"offline-run-*-{run_id}")
    assert (run_dir / f"run-{run_id}.wandb").stat().st_size > 0
    # the same averages went to metrics.jsonl; W&B's summary holds the last record
    recs = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [2, 4] and recs[-1]["total"] == 2.5
    _run(tmp_path, steps=6, start=4)  # --resume: the same W&B run
    assert (tmp_path / "wandb_run_id").read_text().strip() == run_id
    # every run folder is this run id's: W&B names them offline-run-<time>-<id>, and a second folder
    # made within the same second gets a "-1" suffix, so compare ids, not folder names or counts
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert runs and all(re.fullmatch(rf"offline-run-\d{{8}}_\d{{6}}-{run_id}(-\d+)?", r.name) for r in runs), runs
    assert all([f.name for f in r.glob("run-*.wandb")] == [f"run-{run_id}.wandb"] for r in runs), runs


def test_logged_values_and_step(tmp_path, monkeypatch):
    calls = []

    class Run:
        def log(self, rec, step):
            calls.append(("log", step, rec))

        def finish(self):
            calls.append(("finish",))

    class FakeWandb:
        @staticmethod
        def init(**kw):
            calls.append(("init", kw))
            return Run()

    monkeypatch.setitem(sys.modules, "wandb", FakeWandb)
    _run(tmp_path, mode="online", steps=4)
    init = calls[0][1]
    assert init["mode"] == "online" and init["dir"] == str(tmp_path) and init["resume"] == "allow"
    assert init["config"] == {"preset": "dummy"} and init["id"] == (tmp_path / "wandb_run_id").read_text().strip()
    logs = [c for c in calls if c[0] == "log"]
    assert [(s, r["total"]) for _, s, r in logs] == [(2, 0.5), (4, 2.5)] and "step" not in logs[0][2]
    assert calls[-1] == ("finish",)


def test_env_default_and_errors(tmp_path, monkeypatch):
    monkeypatch.setenv("MINT_WANDB", "sometimes")
    with pytest.raises(ConfigError, match="'sometimes'"):
        _run(tmp_path, mode=None)
    monkeypatch.setenv("MINT_WANDB", "off")
    _run(tmp_path, mode=None)
    assert not (tmp_path / "wandb_run_id").exists()
    monkeypatch.setitem(sys.modules, "wandb", None)  # not installed
    with pytest.raises(ConfigError, match="pip install wandb"):
        _run(tmp_path, mode="offline")
