"""`mint_jax/quickstart/stages.py` and the report's chain check, on stages that write small files: skip when done,
resume an interrupted resumable stage, redo a stage whose inputs or outputs changed, SIGTERM as `Interrupted`.
A SIGTERM / Ctrl-C at any moment stops the pipeline (`pipeline.run_plan`, `cmd_quickstart`) with nothing downstream
run: inside a stage, between two stages, and one whose exception Python dropped (raised inside a `__del__`,
where it is printed as "Exception ignored" and the code goes on); the trainers' loop (`lifecycle.step_loop`)
stops at its next step for such a signal, and for a SIGTERM after its last check. The real pipeline,
interrupted in its trainer stages and resumed, is tests/test_quickstart.py."""

import argparse
import gc
import json
import os
import signal

import pytest

from mint_jax.errors import EXIT_INTERRUPTED, EXIT_TERMINATED
from mint_jax.quickstart import estimate, pipeline, stages
from mint_jax.quickstart.report import ReportError, check_chain, machine_description

# a signal's exception raised inside a finalizer is reported through sys.unraisablehook, not raised: expected here
DROPPED = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@pytest.fixture(autouse=True)
def _sigint_as_a_terminal_delivers_it():
    """A process started in the background (`nohup`, `cmd &` in a script, some CI runners) inherits SIGINT
    ignored, and `interruptions()` rightly keeps it ignored; these tests are about Ctrl-C at a terminal."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


EXIT = {signal.SIGTERM: EXIT_TERMINATED, signal.SIGINT: EXIT_INTERRUPTED}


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


def test_records_stay_valid_in_a_copied_run_folder(tmp_path):
    """Paths inside the run folder are recorded as OUT/...: the copy's stage (its inputs naming the copy's paths) is
    done; a path outside the folder stays as it is, so changing it still redoes the stage."""
    import shutil

    def made(out, outside="/data/x"):
        return _stage(out, inputs={"dataset": str(out / "demos"), "init": f"{out / 'policy'}@300", "other": outside})[0]

    a, b = tmp_path / "a", tmp_path / "b"
    rec = stages.run_stage(made(a), a / "stages", say=lambda m: None)
    assert rec["inputs"] == {"dataset": "OUT/demos", "init": "OUT/policy@300", "other": "/data/x"}
    shutil.copytree(a, b)
    assert stages.status(made(b), b / "stages") == "done"
    assert stages.run_stage(made(b), b / "stages", say=lambda m: None)["id"] == rec["id"]
    assert stages.status(made(b, outside="/data/y"), b / "stages") == "run"
    # a record written before paths were portable (they were as given) still counts as the same inputs
    old = json.loads((a / "stages" / "s.json").read_text())
    old["inputs"] = {"dataset": str(a / "demos"), "init": f"{a / 'policy'}@300", "other": "/data/x"}
    (a / "stages" / "s.json").write_text(json.dumps(old))
    assert stages.status(made(a), a / "stages") == "done"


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
    check_chain(recs)  # no recovery round: the evaluation made from the policy
    with pytest.raises(ReportError, match="'evaluation' was made from policy p0"):
        check_chain({**recs, "evaluation": _rec("e1", policy="p0")})
    with pytest.raises(ReportError, match="'policy' has no complete record"):
        check_chain({**recs, "policy": {**recs["policy"], "complete": False}})
    # with the recovery round: the evaluation made from the refined policy, that from the recovery demonstrations
    full = {
        **recs,
        "recovery": _rec("r1", policy="p1"),
        "refine": _rec("f1", demos="d1", tokenizer="t1", policy="p1", recovery="r1"),
        "evaluation": _rec("e2", refine="f1"),
    }
    check_chain(full)
    with pytest.raises(ReportError, match="'refine' was made from recovery r0"):
        check_chain({**full, "refine": _rec("f1", demos="d1", tokenizer="t1", policy="p1", recovery="r0")})
    with pytest.raises(ReportError, match="'evaluation' was made from refine None"):
        check_chain({**full, "evaluation": _rec("e1", policy="p1")})  # the unrefined policy's evaluation
    with pytest.raises(ReportError, match="'refine' has no complete record"):
        check_chain({k: v for k, v in full.items() if k != "refine"})


def test_the_machine_is_named_with_family_model_clock_and_cores():
    cpuinfo = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n"
    cpuinfo += "cpu MHz\t\t: 1996.248\n\nprocessor\t: 1\ncpu family\t: 99\nmodel name\t: other\n"
    cores = len(os.sched_getaffinity(0))
    assert machine_description(cpuinfo) == f"AMD EPYC (family 23 model 1, 2.0 GHz, {cores} cores)"
    assert machine_description("").endswith(f"({cores} cores)")  # no /proc/cpuinfo: still the cores


def test_the_remaining_time_follows_this_machines_pace():
    est = {"demos": 100.0, "tokenizer": 200.0, "policy": 300.0}
    msg = pipeline.pace_message({"demos": 300.0}, est, ["tokenizer", "policy"])
    assert msg == "the remaining stages ≈ 25.0 min at this machine's pace (x 3.0 the reference)"
    msg = pipeline.pace_message({"demos": 50.0, "tokenizer": 250.0}, est, ["policy"])  # 300 s for 300 s estimated
    assert msg == "the remaining stages ≈ 5.0 min at this machine's pace (x 1.0 the reference)"
    assert pipeline.pace_message({"demos": 300.0}, est, []) == ""


def test_the_estimate_grows_with_the_work():
    small = estimate(dict(episodes=2, tokenizer_steps=20, policy_steps=20, episodes_per_task=1), 2)
    full = estimate(
        dict(episodes=80, tokenizer_steps=2000, policy_steps=3000, recovery_episodes=60, refine_steps=1000,
             episodes_per_task=24),
        4,
    )  # fmt: skip
    assert set(small) == set(full) == {"demos", "tokenizer", "policy", "recovery", "refine", "evaluation"}
    assert all(full[k] > small[k] > 0 for k in small)


# ------------------------------------------------------------------ a signal at any moment stops the pipeline
class _Finalized:
    """An object in a reference cycle whose `__del__` (run by the GC, as a tf / jax / tqdm object's is) gets
    signal `sig`: the handler's exception is raised inside the finalizer, where Python drops it."""

    def __init__(self, sig):
        self.sig, self.cycle = sig, self

    def __del__(self):
        os.kill(os.getpid(), self.sig)
        for _ in range(1000):  # the handler runs at the next bytecode at the latest
            pass


def _signal_dropped(sig):
    """`sig` arrives while the GC finalizes an object: its exception is printed and lost."""
    _Finalized(sig)
    gc.collect()


def _signal(sig):
    os.kill(os.getpid(), sig)
    for _ in range(1000):
        pass


def _plan(tmp_path, names, ran, *, in_run=None, in_inputs=None):
    """`pipeline.run_plan`'s entries for stages `names` that write `out.txt` and append their name to `ran`;
    `in_run` / `in_inputs` {name: fn} run `fn()` inside that stage's `run` / while its inputs are read."""
    in_run, in_inputs = in_run or {}, in_inputs or {}

    def stage(name):
        def run(resume):
            ran.append(name)
            (tmp_path / name / "out.txt").write_text(name)
            in_run.get(name, lambda: None)()
            return {"average_success": 0.5} if name == "evaluation" else {"files": stages.digest_files(tmp_path / name)}

        def inputs():
            in_inputs.get(name, lambda: None)()
            return {"n": 1}

        return name, inputs, run, False, lambda: (tmp_path / name / "out.txt").exists()

    return [stage(n) for n in names], {n: tmp_path / n for n in names}


def _records(recs):
    return {p.stem: json.loads(p.read_text()) for p in recs.glob("*.json")}


@DROPPED
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_dropped_inside_a_stage_leaves_it_incomplete(tmp_path, sig):
    """The stage's `run` returns normally after the signal's exception was lost: it is not recorded complete."""
    recs = tmp_path / "stages"
    s, calls = _stage(tmp_path)
    run = s.run
    s.run = lambda resume: (_signal_dropped(sig), run(resume))[1]
    with pytest.raises(stages.Interrupted) as e:
        with stages.interruptions():
            stages.run_stage(s, recs, say=lambda m: None)
    assert e.value.stage == "s" and e.value.exit_code == EXIT[sig] and calls == [False]
    assert e.value.signal_name == sig.name and "its outputs are not recorded" in str(e.value)
    rec = json.loads((recs / "s.json").read_text())
    assert rec["complete"] is False and "outputs" not in rec and stages.status(s, recs) == "resume"


@DROPPED
@pytest.mark.parametrize(
    "moment",
    ["dropped in b", "dropped after a is recorded", "in b's inputs", "dropped in b's inputs", "in b"],
)
def test_nothing_downstream_runs_after_a_sigterm(tmp_path, moment):
    """SIGTERM inside stage b, between a and b (while the pipeline reads b's inputs, or as a's completion is
    reported), raised or dropped: the `Interrupted` names b, b is not complete and c never starts."""
    ran, say = [], lambda m: None
    hooks = {
        "dropped in b": dict(in_run={"b": lambda: _signal_dropped(signal.SIGTERM)}),
        "in b": dict(in_run={"b": lambda: _signal(signal.SIGTERM)}),
        "in b's inputs": dict(in_inputs={"b": lambda: _signal(signal.SIGTERM)}),
        "dropped in b's inputs": dict(in_inputs={"b": lambda: _signal_dropped(signal.SIGTERM)}),
        "dropped after a is recorded": {},
    }[moment]
    if moment == "dropped after a is recorded":  # `say` reports a's time once its complete record is written
        say = lambda m: _signal_dropped(signal.SIGTERM) if m.startswith("a: ") else None  # noqa: E731
    plan, dirs = _plan(tmp_path, "abc", ran, **hooks)
    info = {"records": {}, "timings_s": {}}
    with pytest.raises(stages.Interrupted) as e:
        with stages.interruptions():
            pipeline.run_plan(plan, dirs, tmp_path / "stages", info, say=say)
    assert e.value.stage == "b" and e.value.exit_code == EXIT_TERMINATED, str(e.value)
    recs = _records(tmp_path / "stages")
    assert recs["a"]["complete"] and "c" not in recs and "c" not in ran and set(info["records"]) == {"a"}
    assert recs.get("b", {}).get("complete") in (None, False)
    assert ran == (["a", "b"] if moment.endswith("in b") else ["a"])


@DROPPED
def test_leaving_interruptions_raises_for_a_dropped_signal():
    """A signal lost after the last check still ends the block with `Interrupted`; the handlers come back."""
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    with pytest.raises(stages.Interrupted) as e:
        with stages.interruptions():
            _signal_dropped(signal.SIGTERM)
    assert e.value.exit_code == EXIT_TERMINATED and "dropped" in str(e.value)
    assert {s: signal.getsignal(s) for s in before} == before and stages.caught() is None


def test_interruptions_records_ctrl_c_unless_it_is_ignored():
    """Ctrl-C raises KeyboardInterrupt as before, and is recorded (`caught`): one whose KeyboardInterrupt was
    swallowed still ends the block (exit 130). A background job's ignored SIGINT stays ignored."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(stages.Interrupted) as e:
            with stages.interruptions():
                with pytest.raises(KeyboardInterrupt):
                    _signal(signal.SIGINT)
                assert stages.caught() == "SIGINT"
        assert e.value.exit_code == EXIT_INTERRUPTED and signal.getsignal(signal.SIGINT) is signal.default_int_handler
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with stages.interruptions():
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            _signal(signal.SIGINT)
            assert stages.caught() is None
    finally:
        signal.signal(signal.SIGINT, old)


def _quickstart_args(out):
    return argparse.Namespace(
        out=str(out),
        task=None,
        dummy=True,
        overwrite=False,
        seed=0,
        no_progress=True,
        physics="auto",
        **dict.fromkeys(pipeline.DEFAULTS),
    )


@DROPPED
@pytest.mark.parametrize(
    "sig, how, where, message",
    [
        (signal.SIGTERM, "dropped", "in_run", "stopped in the tokenizer stage (SIGTERM while it ran; its outputs"),
        (signal.SIGINT, "dropped", "in_run", "stopped in the tokenizer stage (SIGINT while it ran; its outputs"),
        (signal.SIGTERM, "raised", "in_inputs", "stopped in the tokenizer stage (SIGTERM)"),
        (signal.SIGINT, "raised", "in_inputs", "interrupted in the tokenizer stage (Ctrl-C)"),
    ],
    ids=["SIGTERM-dropped-in-stage", "SIGINT-dropped-in-stage", "SIGTERM-at-its-start", "SIGINT-at-its-start"],
)
def test_the_quickstart_command_stops_with_one_line_and_the_exit_code(
    tmp_path, monkeypatch, capsys, sig, how, where, message
):
    """`mint quickstart` (its stages stood in for): a signal in the tokenizer stage, raised or dropped, returns
    143 / 130 with one line naming the stage; policy and evaluation never start."""
    ran, out = [], tmp_path / "qs"
    send = _signal_dropped if how == "dropped" else _signal
    names = ["demos", "tokenizer", "policy", "evaluation"]
    plan, dirs = _plan(out, names, ran, **{where: {"tokenizer": lambda: send(sig)}})

    def run(out_dir, **_):
        info = {"records": {}, "timings_s": {}}
        pipeline.run_plan(plan, dirs, out / "stages", info, say=lambda m: None)
        info["timings_s"]["total"] = 0.0
        return info

    monkeypatch.setattr(pipeline, "run", run)
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        rc = pipeline.cmd_quickstart(_quickstart_args(out))
    finally:
        signal.signal(signal.SIGINT, old)
    lines = [x for x in capsys.readouterr().out.splitlines() if x.startswith("mint:")]
    assert rc == EXIT[sig] and len(lines) == 1 and message in lines[0], (rc, lines)
    assert "policy" not in ran and "evaluation" not in ran
    assert set(_records(out / "stages")) <= {"demos", "tokenizer"}


@DROPPED
def test_the_mint_command_ends_the_process_with_the_exit_code(tmp_path, monkeypatch, capsys):
    """Run as `mint quickstart` (its parser), an interrupted run ends the process with the code (`os._exit`,
    after the message): the teardown of a jit compile the signal cut short cannot turn 143 into a segfault."""
    out, ran, ended = tmp_path / "qs", [], []
    plan, dirs = _plan(out, ["demos", "tokenizer"], ran, in_run={"demos": lambda: _signal_dropped(signal.SIGTERM)})

    def run(out_dir, **_):
        pipeline.run_plan(plan, dirs, out / "stages", {"records": {}, "timings_s": {}}, say=lambda m: None)

    class Ended(BaseException):
        pass

    def end(code):
        ended.append((code, capsys.readouterr().out))
        raise Ended

    monkeypatch.setattr(pipeline, "run", run)
    monkeypatch.setattr(pipeline.os, "_exit", end)
    parser = argparse.ArgumentParser()
    pipeline.register(parser.add_subparsers())
    args = parser.parse_args(["quickstart", "--dummy", "--out", str(out), "--no-progress"])
    with pytest.raises(Ended):
        args.func(args)
    assert len(ended) == 1 and ended[0][0] == EXIT_TERMINATED and "stopped in the demos stage" in ended[0][1]
    assert ran == ["demos"]


# ------------------------------------------------------------------ the trainers' step loop
def _step_loop(saves, *, steps=10):
    """`lifecycle.step_loop` over a counter state (a checkpoint every 2 steps); `saves` gets (state, step,
    wait) of every checkpoint. Returns (step, preempted)."""
    from mint_jax.train.lifecycle import step_loop

    class Log:
        def step(self, i, metrics, batch_size):
            return {"total": float(metrics)}

    def save(state, step, wait=False):
        saves.append((state, step, wait))
        return step

    _, step, _, preempted = step_loop(
        0,
        lambda st, b: (st + 1, b, 1),
        iter(range(100)),
        start=0,
        steps=steps,
        log=Log(),
        checkpoint_every=2,
        on_nonfinite="stop",
        save=save,
    )
    return step, preempted


@DROPPED
def test_a_trainer_stops_at_its_next_step_for_a_sigterm_dropped_before_its_loop(capsys):
    """SIGTERM dropped while the trainer set up (compiling, the data stream): the loop stops after step 1 with
    its checkpoint, as for a SIGTERM in the loop, instead of training on; the pipeline then stops too."""
    from mint_jax.train.lifecycle import stop_when

    saves = []
    with pytest.raises(stages.Interrupted):
        with stages.interruptions(), stop_when(stages.caught):
            _signal_dropped(signal.SIGTERM)
            assert _step_loop(saves) == (1, True)
    assert saves == [(1, 1, True)] and "stopped at step 1 (checkpoint written)" in capsys.readouterr().out


@DROPPED
def test_a_trainer_checkpoints_and_raises_for_a_ctrl_c_dropped_before_its_loop():
    from mint_jax.train.lifecycle import stop_when

    saves = []
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with stages.interruptions(), stop_when(stages.caught):
                _signal_dropped(signal.SIGINT)
                _step_loop(saves)
    finally:
        signal.signal(signal.SIGINT, old)
    assert saves == [(1, 1, True)]


def test_a_sigterm_after_the_loops_last_check_counts_as_preempted(monkeypatch, capsys):
    """SIGTERM reaches the loop's handler just after its last step's stop check (before the handler is put
    back): the run is preempted (its last checkpoint written, no final evaluation), not finished."""
    from mint_jax.train import common

    stop = common.Preemption.stop

    def late(self, step):
        answer = stop(self, step)
        if step == 10:
            signal.raise_signal(signal.SIGTERM)
        return answer

    monkeypatch.setattr(common.Preemption, "stop", late)
    saves = []
    assert _step_loop(saves) == (10, True)
    assert saves[-1] == (10, 10, False) and "SIGTERM received after step 10's stop check" in capsys.readouterr().out


def test_the_recovery_round_needs_both_of_its_settings(tmp_path):
    """Recovery episodes without refinement steps (or the reverse) is refused before anything runs; unknown
    parameters too."""
    from mint_jax.errors import ConfigError

    for params in ({"refine_steps": 0}, {"recovery_episodes": 0}):
        with pytest.raises(ConfigError, match="the recovery round needs both > 0"):
            pipeline.run(tmp_path / "qs", params=params, progress=False)
    with pytest.raises(ValueError, match="unknown quickstart parameters"):
        pipeline.run(tmp_path / "qs", params={"refine_step": 10}, progress=False)
    assert not (tmp_path / "qs").exists()
