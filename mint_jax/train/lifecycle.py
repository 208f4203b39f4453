"""The training life cycle both trainers share (`mint train tokenizer`, `mint train policy`).

    summary = run(trainer, workdir, resume=..., overwrite=..., progress=..., wandb=...)

One run, in order:

    WORKDIR prepared              the --resume / --overwrite rules (`common.prepare_workdir_all`)
    --resume                      the config section the checkpoint depends on must equal config.json's;
                                  the latest complete checkpoint is restored (none yet: start at step 0)
    config.json, norm_stats.json  written (process 0), with `resumed_from_step`
    already at cfg.steps          return at once
    the state                     the trainer's fresh one, or the restored one
    the data stream               one per (data seed, run seed), continued from the position saved
                                  with the checkpoint (`common.save_data_position`)
    the loop                      `common.run_loop`: logs (`TrainLogger`), checkpoints (+ data position),
                                  SIGTERM -> checkpoint and return, Ctrl-C -> checkpoint and re-raise;
                                  plus (`step_loop`) a stop a caller asked for (`stop_when`) at each step;
                                  a SIGTERM after the loop's last check also counts as preempted
    the summary                   steps, last logged record, throughput, checkpoint path, plus the
                                  trainer's final evaluation (`Trainer.finish`; a --resume of a run stopped
                                  after its last checkpoint but before that evaluation runs only it)

What differs between the trainers is a `Trainer`: the config section a resume checks, the checkpoint's
items and assets, the state (fresh, abstract, placed), the step, the data config, the logger's units
and the evaluation.

Test hook: `MINT_TEST_SIGNAL_AT_STEP=STEP:SIGNAL[:PROCESS]` (e.g. `3:SIGTERM`, `5:SIGKILL`,
`2:SIGTERM:1`), read once when a run starts, makes the process (only process PROCESS of a multi-process
run, if given) send itself SIGNAL when step STEP has completed (logged, evaluated, its periodic
checkpoint started), so the kill / preemption / Ctrl-C tests stop at an exact step instead of racing a
timer. Unset in normal use.
"""

from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil
import signal
import time
from collections.abc import Callable

import jax

from mint_jax.data.config import DataConfig
from mint_jax.errors import ConfigError
from mint_jax.files import atomic_write_text, checkpoint_manager
from mint_jax.train.common import (
    data_position_dir,
    is_primary,
    prepare_workdir_all,
    restore_train_state,
    resume_data_position,
    run_loop,
    save_data_position,
    save_train_state,
)
from mint_jax.train.logging import TrainLogger

SIGNAL_AT_STEP = "MINT_TEST_SIGNAL_AT_STEP"

# `stop_when`'s checks, asked after every step of every run in this process (the innermost last)
_STOP_CHECKS: list[Callable[[], str | None]] = []


class Trainer:
    """The parts of a run specific to one trainer; `run` does the rest. A subclass sets `cfg` (a train config:
    name, seed, steps, data, log_every, checkpoint_every, keep_checkpoints, optim.on_nonfinite, to_dict)
    and the class attributes, and implements the methods that raise here."""

    kind: str  # "tokenizer" / "policy" (messages)
    section: str  # the config.json key a --resume must match ("sdat" / "policy")
    items: tuple[str, ...]  # the checkpoint's orbax items
    unit: str = "chunks"  # what one batch row is: the logger's unit, the summary's `<unit>_per_s`

    def section_config(self) -> dict:
        """The current value of config.json's `section`."""
        raise NotImplementedError

    def norm_stats(self, resumed: pathlib.Path | None):
        """The statistics the data are normalised with (None: none), `resumed` the workdir of a resumed run."""
        raise NotImplementedError

    def abstract_state(self) -> dict:
        """The train state's `jax.eval_shape` skeleton (the restore target)."""
        raise NotImplementedError

    def put_state(self, state: dict) -> dict:
        """Host values -> the state on the devices."""
        raise NotImplementedError

    def init_state(self) -> dict:
        """The step-0 state, on the devices."""
        raise NotImplementedError

    def prepare(self, state: dict):
        """Once, before the loop: `one_step(state, batch) -> (state, metrics, batch size)` for this state."""
        raise NotImplementedError

    def data_config(self) -> DataConfig:
        """The training stream's config (its seed is set by `run`)."""
        raise NotImplementedError

    def assets(self, step: int) -> dict:
        """The checkpoint's JSON item at `step`."""
        raise NotImplementedError

    def extra_items(self) -> dict:
        """Further named param trees saved with each checkpoint."""
        return {}

    def logger_options(self) -> dict:
        """Further `TrainLogger` arguments (FLOPs per item, peak FLOPs)."""
        return {}

    def after_step(self, state: dict, step: int, log: TrainLogger, workdir: pathlib.Path) -> None:
        """After each step, before its checkpoint (a periodic evaluation)."""

    def finish(self, state: dict, step: int, workdir: pathlib.Path, preempted: bool) -> dict:
        """After the loop (the final evaluation); returns entries for the summary."""
        return {}

    def finished(self, workdir: pathlib.Path) -> bool:
        """Whether `finish`'s files are in `workdir` (a run stopped after its last checkpoint has none: a
        --resume then restores that step and runs `prepare` + `finish` only)."""
        return True


def run(
    trainer: Trainer,
    workdir,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    wandb: str | None = None,
) -> dict:
    """Train (or continue) `trainer.cfg` in `workdir`; returns the summary (see the module docstring)."""
    existed = pathlib.Path(workdir).expanduser().exists()
    wd = prepare_workdir_all(workdir, resume=resume, overwrite=overwrite)
    mgr = checkpoint_manager(wd / "checkpoints", max_to_keep=trainer.cfg.keep_checkpoints, item_names=trainer.items)
    try:
        return _run(trainer, wd, mgr, resume=resume, progress=progress, wandb=wandb)
    except BaseException:
        # a run that fails before writing anything (a bad --norm-stats file, ...) leaves no empty workdir behind
        if not existed and is_primary() and not any(p.is_file() for p in wd.rglob("*")):
            shutil.rmtree(wd, ignore_errors=True)
        raise
    finally:
        mgr.close()


def _run(trainer: Trainer, wd: pathlib.Path, mgr, *, resume: bool, progress: bool, wandb) -> dict:
    """The body of `run`, inside its clean-up."""
    cfg, signal_hook = trainer.cfg, signal_at_step(os.environ.get(SIGNAL_AT_STEP))
    start, latest = 0, None
    if resume:
        check_resume_config(wd, trainer.kind, trainer.section, trainer.section_config())
        latest = mgr.latest_step()
        if latest is None:  # e.g. killed before its first checkpoint completed: a requeued job starts over
            print(f"mint: --resume: {wd / 'checkpoints'} holds no complete checkpoint yet; starting at step 0")
    stats = trainer.norm_stats(wd if latest is not None else None)
    if latest is not None:
        state = trainer.put_state(restore_train_state(mgr, trainer.abstract_state(), latest))
        start = int(jax.device_get(state["step"]))
        print(f"mint: resuming {wd} from step {start}")
    if is_primary():
        atomic_write_text(
            wd / "config.json", json.dumps({**cfg.to_dict(), "resumed_from_step": start or None}, indent=2)
        )
        if stats is not None:
            stats.save(wd / "norm_stats.json")
    if start >= cfg.steps:
        print(f"mint: {wd} is already at step {start} of {cfg.steps}; pass --steps N > {start} to train longer")
        summary = {"workdir": str(wd), "start_step": start, "step": start, "trained_steps": 0}
        if latest is not None and not trainer.finished(wd):
            print(f"mint: {wd}: step {start} has no final evaluation (stopped after its checkpoint); running it")
            trainer.prepare(state)
            summary.update(checkpoint=str(wd / "checkpoints" / str(start)), preempted=False)
            summary.update(trainer.finish(state, start, wd, False))
        return summary
    if latest is None:
        state = trainer.init_state()
    one_step = trainer.prepare(state)
    batches = _data_stream(trainer, stats, wd, start)
    log = TrainLogger(
        wd,
        total_steps=cfg.steps,
        start_step=start,
        log_every=cfg.log_every,
        progress=progress,
        unit=trainer.unit,
        writes=is_primary(),
        wandb=wandb,
        run_name=f"{cfg.name} {wd.name}",
        run_config=cfg.to_dict(),
        **trainer.logger_options(),
    )
    t_start = time.perf_counter()

    def save(state, step, wait=False):
        save_data_position(wd, step, batches, mgr.all_steps())
        return save_train_state(mgr, state, trainer.assets(step), extra=trainer.extra_items(), wait=wait)

    try:
        state, step, last, preempted = step_loop(
            state,
            one_step,
            batches,
            start=start,
            steps=cfg.steps,
            log=log,
            checkpoint_every=cfg.checkpoint_every,
            on_nonfinite=cfg.optim.on_nonfinite,
            save=save,
            after_step=lambda state, step: trainer.after_step(state, step, log, wd),
            test_hook=signal_hook,
        )
    finally:
        tput = log.throughput()
        log.close()
        mgr.wait_until_finished()
    summary = {
        "workdir": str(wd),
        "start_step": start,
        "step": step,
        "trained_steps": step - start,
        "last": last,
        f"{trainer.unit}_per_s": tput,
        "seconds": time.perf_counter() - t_start,
        "checkpoint": str(wd / "checkpoints" / str(step)),
        "preempted": preempted,
    }
    return {**summary, **trainer.finish(state, step, wd, preempted)}


@contextlib.contextmanager
def stop_when(check: Callable[[], str | None]):
    """While inside, every run's step loop asks `check()` at the end of each step; a signal name stops the run
    there as that signal would: 'SIGTERM' checkpoints and returns `preempted`, 'SIGINT' checkpoints and raises
    KeyboardInterrupt. For a caller whose own handler caught a signal whose exception may have been dropped
    before it reached the loop (`quickstart/stages.py`: one raised inside a `__del__` is printed and lost)."""
    _STOP_CHECKS.append(check)
    try:
        yield
    finally:
        _STOP_CHECKS.remove(check)


def stop_requested() -> str | None:
    """The signal a `stop_when` check names (the innermost first; None: none)."""
    for check in reversed(_STOP_CHECKS):
        sig = check()
        if sig is not None:
            return sig
    return None


class _StepEnd:
    """`run_loop`'s `at_step_end` in `step_loop`: the test hook, then a requested stop (`stop_when`: a SIGTERM
    goes to the loop's own handler, once; a SIGINT raises KeyboardInterrupt)."""

    def __init__(self, test_hook: Callable[[int], None] | None):
        self.test_hook, self.delivered = test_hook, False

    def __call__(self, step: int) -> None:
        if self.test_hook is not None:
            self.test_hook(step)
        sig = stop_requested()
        if sig == "SIGINT":
            raise KeyboardInterrupt
        if sig is not None and not self.delivered:
            self.delivered = True
            print(f"mint: {sig} caught before step {step} ended (its exception was lost): stopping", flush=True)
            signal.raise_signal(signal.Signals[sig])  # the loop's handler: checkpoint and stop at this step


def step_loop(state, one_step, batches, *, test_hook: Callable[[int], None] | None = None, **loop_options):
    """`common.run_loop(state, one_step, batches, **loop_options)` with `test_hook(step)` (`signal_at_step`) at
    each step's end and a stop a caller asked for (`stop_when`), taken at the end of the next step. Returns
    run_loop's (state, step, last logged record, preempted)."""
    return run_loop(state, one_step, batches, at_step_end=_StepEnd(test_hook), **loop_options)


def check_resume_config(wd: pathlib.Path, kind: str, section: str, current: dict) -> None:
    """--resume: config.json's `section` (when there is one) must equal `current` (the checkpoint's shapes and
    its meaning depend on it)."""
    p = wd / "config.json"
    if not p.exists():
        return
    old, new = json.loads(p.read_text()).get(section, {}), json.loads(json.dumps(current))
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if diff:
        raise ConfigError(
            f"--resume: the {kind} config differs from the run in {wd} in {diff}; "
            "resume with the same preset (or --overwrite to start over)"
        )


def _data_stream(trainer: Trainer, stats, wd: pathlib.Path, start: int):
    """The checkpointable batch iterator: one stream per (data seed, run seed), at the position saved with
    checkpoint `start`; a checkpoint without one (older runs) re-seeds from the step instead."""
    cfg, data = trainer.cfg, trainer.data_config()
    exact = start == 0 or data_position_dir(wd, start).exists()
    dcfg = data.replace(seed=data.seed + cfg.seed * 1_000_003 + (0 if exact else start))
    n_dev = jax.device_count()
    if dcfg.batch_size % n_dev:
        raise ConfigError(f"batch size {dcfg.batch_size} is not divisible by the {n_dev} devices")
    from mint_jax.data.pipeline import Loader  # TensorFlow: only where batches are read

    loader = Loader(
        dcfg,
        process_index=jax.process_index(),
        process_count=jax.process_count(),
        norm_stats=[stats] * len(dcfg.datasets),
    )
    batches = loader.checkpointable()
    if start:
        resume_data_position(wd, start, batches)
    return batches


def signal_at_step(spec: str | None):
    """The test hook of `$MINT_TEST_SIGNAL_AT_STEP` (module docstring): `hook(step)` for `run_loop`, or None."""
    if not spec:
        return None
    parts = spec.split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        at, sig = int(parts[0]), signal.Signals[parts[1]]
        process = int(parts[2]) if len(parts) == 3 else None
    except (ValueError, KeyError):
        raise ConfigError(f"${SIGNAL_AT_STEP}={spec!r}: expected STEP:SIGNAL[:PROCESS], e.g. 3:SIGTERM") from None

    def hook(step: int) -> None:
        if step == at and process in (None, jax.process_index()):
            print(f"mint: test hook ${SIGNAL_AT_STEP}: {sig.name} at step {step}", flush=True)
            signal.raise_signal(sig)

    return hook
