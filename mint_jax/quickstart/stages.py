"""Pipeline stages that know what they were made from, resume after an interruption and never mix runs.

    with interruptions():                      # SIGTERM -> `Interrupted`, Ctrl-C -> KeyboardInterrupt
        rec = run_stage(Stage("tokenizer", OUT / "sdat", inputs, run, resumable=True), OUT / "stages")

Each stage has a record, RECORDS/NAME.json (outside the stage's folder, which a trainer may empty):

    {"stage": NAME, "inputs": {...}, "complete": false, "started": ...}            while it runs
    {..., "complete": true, "outputs": {...}, "id": DIGEST, "seconds": ...}        once its outputs are written

`inputs` is everything the stage's outputs depend on: its own parameters and the `id` of each upstream
stage. Paths inside the run folder (the parent of RECORDS) are recorded as `OUT/...`, so a run folder that is
copied or moved keeps its records valid (a copy of a quickstart run is skipped stage by stage where it lands).
`id` is a digest of the inputs and the outputs (e.g. the checkpoint step and a digest of the checkpoint's files),
so a downstream stage's inputs change whenever what it was made from changed.

`run_stage` rules:
- complete, same inputs, outputs present      skipped (the record is returned)
- incomplete, same inputs, `resumable`        `run(resume=True)`: the trainer continues from its last checkpoint
- anything else (new inputs, no record, ...)  the folder is emptied and the stage runs from the start
- `run` raises `Interrupted` / KeyboardInterrupt: the record stays incomplete, nothing downstream runs.

Signals (`interruptions`): the handler first records the signal, then raises in the main thread. The raise
alone is not enough: Python runs a handler at whatever the main thread is executing, and an exception raised
inside a `__del__`, a weakref or GC callback or a generator's clean-up is printed ("Exception ignored in ...",
ending `...stages.Interrupted: SIGTERM`) and dropped, and the code goes on. So the record is checked too
(`check`): by `run_stage` before a stage starts and after its `run` returns (a stage that caught one is not
recorded complete), by the trainers at every step (`train.lifecycle.stop_when`), and when `interruptions`
is left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import pathlib
import shutil
import signal
import threading
import time
from collections.abc import Callable

from mint_jax.files import atomic_write_text


class Interrupted(BaseException):
    """A stage stopped before its outputs were complete: `signal_name` (SIGTERM; SIGINT when a Ctrl-C's own
    KeyboardInterrupt was dropped, `check`), where (`detail`) and the stage (`stage`, set by `named`). A
    BaseException, as KeyboardInterrupt: an `except Exception` on the way (a best-effort plot) lets it pass."""

    def __init__(self, signal_name: str, detail: str = ""):
        super().__init__(f"{signal_name}{f' {detail}' if detail else ''}")
        self.signal_name, self.detail, self.stage = signal_name, detail, None

    @property
    def exit_code(self) -> int:
        return 128 + int(signal.Signals[self.signal_name])


@dataclasses.dataclass
class Stage:
    """`run(resume) -> outputs` (a JSON-able dict) writes the stage's files under `dir`; `outputs_present()`
    says whether they are all there (a record whose files were deleted is redone)."""

    name: str
    dir: pathlib.Path
    inputs: dict
    run: Callable[[bool], dict]
    outputs_present: Callable[[], bool] = lambda: True
    resumable: bool = False


def digest(obj) -> str:
    """A short digest of a JSON-able value (key order does not matter)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def digest_files(root) -> str:
    """A digest of every file under `root` (relative names and bytes): what a checkpoint or dataset holds."""
    root, h = pathlib.Path(root), hashlib.sha256()
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(root)).encode() + b"\0")
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


def record_path(records, name: str) -> pathlib.Path:
    return pathlib.Path(records) / f"{name}.json"


def seed_run(src, dst, stages, dirs) -> None:
    """Start run folder `dst` with run `src`'s stages `stages` (their records) and folders `dirs` (hard links where
    the filesystem allows): the records name `OUT/...` paths, so a pipeline in `dst` skips each of those stages whose
    inputs there are the same, and redoes the others (a redone stage's folder is emptied first: a hard link goes,
    `src`'s file stays). Stages or folders `src` lacks are left out; nothing happens once `dst` has records."""
    src, dst = pathlib.Path(src), pathlib.Path(dst)
    if (dst / "stages").exists():
        return
    (dst / "stages").mkdir(parents=True)
    for d in dirs:
        if (src / d).is_dir():
            shutil.copytree(src / d, dst / d, copy_function=_link_or_copy, dirs_exist_ok=True)
    for s in stages:
        if record_path(src / "stages", s).exists():
            shutil.copy2(record_path(src / "stages", s), record_path(dst / "stages", s))


def _link_or_copy(a, b):
    try:
        os.link(a, b)
    except OSError:
        shutil.copy2(a, b)


def read_record(p) -> dict | None:
    """The record at `p` (None: none, or not readable JSON: the stage is redone)."""
    try:
        return json.loads(pathlib.Path(p).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def portable(obj, root):
    """`obj` (JSON-able) with every string that is a path inside `root` (as given, or resolved) written `OUT/...`."""
    prefixes = sorted({str(pathlib.Path(root)), str(pathlib.Path(root).resolve())}, key=len, reverse=True)

    def fix(x):
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, list):
            return [fix(v) for v in x]
        if isinstance(x, str):
            for pre in prefixes:
                if x == pre or x.startswith(pre + "/"):
                    return "OUT" + x[len(pre) :]
        return x

    return fix(_jsonable(obj))


def _inputs(stage: Stage, records) -> dict:
    return portable(stage.inputs, pathlib.Path(records).parent)


def status(stage: Stage, records) -> str:
    """'done' (skipped), 'resume' (continued) or 'run' (from the start), by the rules above."""
    rec = read_record(record_path(records, stage.name))
    # an older record holds the paths as they were given: compared in the portable form too
    if rec is None or portable(rec.get("inputs"), pathlib.Path(records).parent) != _inputs(stage, records):
        return "run"
    if rec.get("complete"):
        return "done" if stage.outputs_present() else "run"
    return "resume" if stage.resumable else "run"


def run_stage(stage: Stage, records, say: Callable[[str], None] = print) -> dict:
    """Run, resume or skip `stage` (module docstring), its record in folder `records`; returns the complete
    record (with `skipped: True` when it was done earlier). An `Interrupted` raised inside names the stage."""
    with named(stage.name):
        check(stage.name, "before it started")
        how, path = status(stage, records), record_path(records, stage.name)
        if how == "done":
            say(f"{stage.name}: done earlier ({path}), skipped")
            return {**read_record(path), "skipped": True}
        if how == "run" and stage.dir.exists():
            shutil.rmtree(stage.dir)
        stage.dir.mkdir(parents=True, exist_ok=True)
        inputs = _inputs(stage, records)
        started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        _write(path, {"stage": stage.name, "inputs": inputs, "complete": False, "started": started})
        say(f"{stage.name} ..." if how == "run" else f"{stage.name}: resuming the interrupted run")
        t0 = time.time()
        outputs = _jsonable(stage.run(how == "resume"))
        check(stage.name, "while it ran; its outputs are not recorded")
        rec = {
            "stage": stage.name,
            "inputs": inputs,
            "complete": True,
            "outputs": outputs,
            "id": digest([inputs, outputs]),
            "started": started,
            "seconds": round(time.time() - t0, 1),
        }
        _write(path, rec)
        say(f"{stage.name}: {rec['seconds']:.0f} s")
        return rec


@contextlib.contextmanager
def named(stage: str):
    """An `Interrupted` or KeyboardInterrupt raised inside that names no stage yet names `stage` (its `stage`
    attribute: the one-line message says where)."""
    try:
        yield
    except (Interrupted, KeyboardInterrupt) as e:
        e.stage = getattr(e, "stage", None) or stage
        raise


class _Caught:
    """What one `interruptions()` caught: the first signal's name (None: none yet); `quiet` while its handlers
    are put back (the handler then only records, so an exception cannot cut the restoring short)."""

    def __init__(self):
        self.signal: str | None = None
        self.quiet = False


_CAUGHT: list[_Caught] = []  # one per active `interruptions()`, the innermost last


def caught() -> str | None:
    """The signal the innermost `interruptions()` caught ('SIGTERM' / 'SIGINT'; None: none, or not inside)."""
    return _CAUGHT[-1].signal if _CAUGHT else None


def check(stage: str | None = None, detail: str = "") -> None:
    """Raise `Interrupted` (naming `stage`, with `detail`) if `interruptions()` caught a signal: one whose
    exception was dropped on the way (module docstring) still stops the pipeline here."""
    sig = caught()
    if sig is not None:
        e = Interrupted(sig, detail)
        e.stage = stage
        raise e


@contextlib.contextmanager
def interruptions():
    """While inside, SIGTERM raises `Interrupted('SIGTERM')` and SIGINT (Ctrl-C) KeyboardInterrupt in the main
    thread, each recorded first (`caught`, `check`); a signal caught but whose exception was dropped raises
    `Interrupted` when the block is left. A trainer's own SIGTERM handler takes over during its step loop and
    returns `preempted` instead. The old handlers come back after; a SIGINT that was ignored (a background job)
    stays ignored. Outside the main thread: nothing (Python handles signals there only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    mine = _Caught()

    def handle(signum, _frame):
        name = signal.Signals(signum).name
        mine.signal = mine.signal or name
        if mine.quiet:
            return
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Interrupted(name)

    old = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    old = {sig: h for sig, h in old.items() if h is not None and not (sig == signal.SIGINT and h == signal.SIG_IGN)}
    _CAUGHT.append(mine)
    try:
        for sig in old:  # installed inside the `try`: a signal that comes at once still finds them put back
            signal.signal(sig, handle)
        yield
    finally:
        mine.quiet = True
        for sig, h in old.items():
            signal.signal(sig, h)
        _CAUGHT.remove(mine)
    if mine.signal is not None:
        raise Interrupted(mine.signal, "caught, but its exception was dropped on the way")


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=str))


def _write(path: pathlib.Path, rec: dict) -> None:
    atomic_write_text(path, json.dumps(rec, indent=2))
