"""`mint_jax/quickstart/stages.py` and the report's chain check, on stages that write small files: skip when done,
resume an interrupted resumable stage, redo a stage whose inputs or outputs changed, SIGTERM as `Interrupted`.
The real pipeline, interrupted in its trainer stages and resumed, is tests/test_quickstart.py."""

import json
import os
import signal

import pytest

from mint_jax.errors import EXIT_TERMINATED
from mint_jax.quickstart import estimate, stages
from mint_jax.quickstart.report import ReportError, check_chain


def _stage(tmp_path, name="s", inputs=None, *, fail_at=None, resumable=True, calls=None):
    """A stage that counts to 4 in `count.txt`, one line per unit, continuing from what is there on resume."""
    d = tmp_path / name
    calls = [] if calls is None else calls

    def run(resume):
        calls.append(resume)
        done = (d / "count.txt").read_text().split() if resume and (d / "count.txt").exists() else []
        for i in range(len(done), 4):
            if i == fail_at:
                raise stages.Interrupted("SIGTERM", f"at unit {i}")
            done.append(str(i))
            (d / "count.txt").write_text(" ".join(done))
        return {"units": len(done), "files": stages.digest_files(d)}

    return stages.Stage(name, d, inputs or {"n": 4}, run, lambda: (d / "count.txt").exists(), resumable), calls


def test_a_stage_runs_once_and_is_skipped_after(tmp_path):
    recs = tmp_path / "stages"
    s, calls = _stage(tmp_path)
    assert stages.status(s, recs) == "run"
    rec = stages.run_stage(s, recs, say=lambda m: None)
    assert rec["complete"] and rec["outputs"]["units"] == 4 and calls == [False]
    assert json.loads((recs / "s.json").read_text())["id"] == rec["id"]
    assert stages.status(s, recs) == "done"
    again = stages.run_stage(s, recs, say=lambda m: None)
    assert again["skipped"] and again["id"] == rec["id"] and calls == [False]


def test_an_interrupted_resumable_stage_continues(tmp_path):
    recs = tmp_path / "stages"
    s, calls = _stage(tmp_path, fail_at=2)
    with pytest.raises(stages.Interrupted) as e:
        stages.run_stage(s, recs, say=lambda m: None)
    assert e.value.exit_code == EXIT_TERMINATED == 143 and "at unit 2" in str(e.value) and e.value.stage == "s"
    rec = json.loads((recs / "s.json").read_text())
    assert rec["complete"] is False and "outputs" not in rec  # nothing downstream may use it
    assert stages.status(s, recs) == "resume"
    s2, calls2 = _stage(tmp_path)
    rec = stages.run_stage(s2, recs, say=lambda m: None)
    assert calls2 == [True] and (tmp_path / "s" / "count.txt").read_text() == "0 1 2 3"
    # the same outputs as a run never interrupted: the same id
    fresh, _ = _stage(tmp_path / "fresh")
    assert stages.run_stage(fresh, tmp_path / "fresh_stages", say=lambda m: None)["id"] == rec["id"]


def test_an_interrupted_stage_that_cannot_resume_starts_over(tmp_path):
    recs = tmp_path / "stages"
    s, _ = _stage(tmp_path, fail_at=2, resumable=False)
    with pytest.raises(stages.Interrupted):
        stages.run_stage(s, recs, say=lambda m: None)
    (tmp_path / "s" / "stray").write_text("x")
    s2, calls = _stage(tmp_path, resumable=False)
    assert stages.status(s2, recs) == "run"
    stages.run_stage(s2, recs, say=lambda m: None)
    assert calls == [False] and sorted(p.name for p in (tmp_path / "s").iterdir()) == ["count.txt"]


def test_new_inputs_or_missing_outputs_redo_the_stage(tmp_path):
    recs = tmp_path / "stages"
    s, _ = _stage(tmp_path)
    first = stages.run_stage(s, recs, say=lambda m: None)
    s2, calls = _stage(tmp_path, inputs={"n": 4, "upstream": "abc"})
    assert stages.status(s2, recs) == "run"
    second = stages.run_stage(s2, recs, say=lambda m: None)
    assert calls == [False] and second["id"] != first["id"]  # the id covers the inputs: downstream redoes too
    (tmp_path / "s" / "count.txt").unlink()
    assert stages.status(s2, recs) == "run"
    (recs / "s.json").write_text("{not json")
    assert stages.status(s2, recs) == "run"


def test_a_keyboard_interrupt_leaves_the_record_incomplete(tmp_path):
    recs = tmp_path / "stages"

    def run(resume):
        raise KeyboardInterrupt

    s = stages.Stage("k", tmp_path / "k", {"a": 1}, run, resumable=True)
    with pytest.raises(KeyboardInterrupt):
        stages.run_stage(s, recs, say=lambda m: None)
    assert json.loads((recs / "k.json").read_text())["complete"] is False
    assert stages.status(s, recs) == "resume"


def test_sigterm_raises_interrupted_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(stages.Interrupted) as e:
        with stages.interruptions():
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(10_000_000):  # the handler runs at the next bytecode
                pass
    assert e.value.signal_name == "SIGTERM" and e.value.exit_code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before
    assert not isinstance(e.value, Exception)  # an `except Exception` (a best-effort plot) lets it pass


def test_digests_follow_content_not_order(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x").write_bytes(b"1")
    (tmp_path / "a" / "y").write_bytes(b"2")
    d = stages.digest_files(tmp_path / "a")
    (tmp_path / "a" / "y").write_bytes(b"3")
    assert stages.digest_files(tmp_path / "a") != d
    assert stages.digest({"a": 1, "b": [2]}) == stages.digest({"b": [2], "a": 1}) != stages.digest({"a": 2})


def _rec(id_, **inputs):
    return {"complete": True, "id": id_, "inputs": inputs}


def test_the_report_refuses_records_of_different_runs():
    recs = {
        "demos": _rec("d1"),
        "tokenizer": _rec("t1", demos="d1"),
        "policy": _rec("p1", demos="d1", tokenizer="t1"),
        "evaluation": _rec("e1", policy="p1"),
    }
    check_chain(recs)
    with pytest.raises(ReportError, match="'evaluation' was made from policy p0"):
        check_chain({**recs, "evaluation": _rec("e1", policy="p0")})
    with pytest.raises(ReportError, match="'policy' has no complete record"):
        check_chain({**recs, "policy": {**recs["policy"], "complete": False}})


def test_the_estimate_grows_with_the_work():
    small = estimate(dict(episodes=2, tokenizer_steps=20, policy_steps=20, episodes_per_task=1), 2)
    full = estimate(dict(episodes=80, tokenizer_steps=2000, policy_steps=3000, episodes_per_task=24), 4)
    assert set(small) == set(full) == {"demos", "tokenizer", "policy", "evaluation"}
    assert all(full[k] > small[k] > 0 for k in small)
