"""Pipeline stages that know what they were made from, resume after an interruption and never mix runs.

    with interruptions():                      # SIGTERM -> `Interrupted` (Ctrl-C stays KeyboardInterrupt)
        rec = run_stage(Stage("tokenizer", OUT / "sdat", inputs, run, resumable=True), OUT / "stages")

Each stage has a record, RECORDS/NAME.json (outside the stage's folder, which a trainer may empty):

    {"stage": NAME, "inputs": {...}, "complete": false, "started": ...}            while it runs
    {..., "complete": true, "outputs": {...}, "id": DIGEST, "seconds": ...}        once its outputs are written

`inputs` is everything the stage's outputs depend on: its own parameters and the `id` of each upstream
stage. `id` is a digest of the inputs and the outputs (e.g. the checkpoint step and a digest of the
checkpoint's files), so a downstream stage's inputs change whenever what it was made from changed.

`run_stage` rules:
- complete, same inputs, outputs present      skipped (the record is returned)
- incomplete, same inputs, `resumable`        `run(resume=True)`: the trainer continues from its last checkpoint
- anything else (new inputs, no record, ...)  the folder is emptied and the stage runs from the start
- `run` raises `Interrupted` / KeyboardInterrupt: the record stays incomplete, nothing downstream runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import pathlib
import shutil
import signal
import threading
import time
from collections.abc import Callable

from mint_jax.files import atomic_write_text


class Interrupted(BaseException):
    """A stage stopped before its outputs were complete: `signal_name` (SIGTERM) and where (`detail`). A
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


def read_record(p) -> dict | None:
    """The record at `p` (None: none, or not readable JSON: the stage is redone)."""
    try:
        return json.loads(pathlib.Path(p).read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def status(stage: Stage, records) -> str:
    """'done' (skipped), 'resume' (continued) or 'run' (from the start), by the rules above."""
    rec = read_record(record_path(records, stage.name))
    if rec is None or rec.get("inputs") != _jsonable(stage.inputs):
        return "run"
    if rec.get("complete"):
        return "done" if stage.outputs_present() else "run"
    return "resume" if stage.resumable else "run"


def run_stage(stage: Stage, records, say: Callable[[str], None] = print) -> dict:
    """Run, resume or skip `stage` (module docstring), its record in folder `records`; returns the complete
    record (with `skipped: True` when it was done earlier)."""
    how, path = status(stage, records), record_path(records, stage.name)
    if how == "done":
        say(f"{stage.name}: done earlier ({path}), skipped")
        return {**read_record(path), "skipped": True}
    if how == "run" and stage.dir.exists():
        shutil.rmtree(stage.dir)
    stage.dir.mkdir(parents=True, exist_ok=True)
    inputs = _jsonable(stage.inputs)
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    _write(path, {"stage": stage.name, "inputs": inputs, "complete": False, "started": started})
    say(f"{stage.name} ..." if how == "run" else f"{stage.name}: resuming the interrupted run")
    t0 = time.time()
    try:
        outputs = _jsonable(stage.run(how == "resume"))
    except Interrupted as e:
        e.stage = e.stage or stage.name
        raise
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
def interruptions():
    """SIGTERM raises `Interrupted('SIGTERM')` in the main thread while inside (a trainer's own handler
    takes over during its step loop and returns `preempted` instead); the old handler comes back after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, _frame):
        raise Interrupted(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, handle)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _jsonable(obj):
    return json.loads(json.dumps(obj, default=str))


def _write(path: pathlib.Path, rec: dict) -> None:
    atomic_write_text(path, json.dumps(rec, indent=2))
