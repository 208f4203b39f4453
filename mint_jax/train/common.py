"""Pieces every training loop shares: the workdir rules, a hashable params-structure key, and the
single-host data-parallel placement."""

from __future__ import annotations

import pathlib
import shutil
import signal
import threading

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from mint_jax.data.multihost import to_global_batch
from mint_jax.errors import ConfigError, MintError


class TrainError(MintError):
    pass


class Struct:
    """Hashable stand-in for a params tree structure (lru_cache keys)."""

    def __init__(self, treedef, shapes):
        self.treedef, self.shapes = treedef, shapes

    def unflatten(self):
        """The tree with placeholder leaves (for path-based labels)."""
        return self.treedef.unflatten([0] * len(self.shapes))

    def __hash__(self):
        return hash((self.treedef, self.shapes))

    def __eq__(self, other):
        return isinstance(other, Struct) and (self.treedef, self.shapes) == (other.treedef, other.shapes)


def struct_of(params) -> Struct:

    leaves, treedef = jax.tree_util.tree_flatten(params)
    return Struct(treedef, tuple(tuple(x.shape) for x in leaves))


def prepare_workdir(workdir, *, resume: bool, overwrite: bool) -> pathlib.Path:
    """Check the --resume / --overwrite rules; delete the old run with --overwrite."""
    wd = pathlib.Path(workdir).expanduser().resolve()
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other: continue the run or replace it")
    if wd.exists() and not wd.is_dir():
        raise ConfigError(f"workdir {wd} exists and is not a directory")
    nonempty = wd.is_dir() and any(wd.iterdir())
    if resume:
        if not (wd / "checkpoints").is_dir():
            raise ConfigError(f"--resume: {wd} has no checkpoints to continue from")
        return wd
    if nonempty:
        if not overwrite:
            raise ConfigError(
                f"workdir {wd} exists and is not empty: pass --resume to continue its "
                "training or --overwrite to delete it and start over"
            )
        if not ((wd / "config.json").exists() or (wd / "checkpoints").exists()):
            raise ConfigError(
                f"--overwrite: refusing to delete {wd}: it does not look like a training "
                "workdir (no config.json or checkpoints/)"
            )
        shutil.rmtree(wd)
    wd.mkdir(parents=True, exist_ok=True)
    return wd


def is_primary() -> bool:
    """Process 0: the one that writes config, logs and other workdir files (orbax coordinates checkpoints)."""

    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait for every process (no-op for one)."""

    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def prepare_workdir_all(workdir, *, resume: bool, overwrite: bool) -> pathlib.Path:
    """`prepare_workdir` on process 0, the others wait and use its result (a shared filesystem)."""
    wd = (
        prepare_workdir(workdir, resume=resume, overwrite=overwrite)
        if is_primary()
        else pathlib.Path(workdir).expanduser().resolve()
    )
    barrier("prepare_workdir")
    return wd


def mesh_put(what: str = "training"):
    """(put_state, put_batch) for data parallel training over every device of every process: the state
    replicated (host values must be equal on all processes: same seed, same checkpoint), the batch split
    along its leading axis (each process gives its local rows: `make_array_from_process_local_data`)."""

    devices = jax.local_devices()
    if jax.process_count() == 1 and len(devices) == 1:
        # commit the state to the device as the step's outputs are: an uncommitted first state makes
        # the second step compile the whole program again
        return (lambda s: jax.device_put(s, devices[0])), (lambda a: a)
    mesh = Mesh(np.asarray(jax.devices()), ("data",))
    rep, split = NamedSharding(mesh, P()), NamedSharding(mesh, P("data"))
    return (lambda s: host_to_global(s, jax.tree.map(lambda _: rep, s))), (lambda a: rows_to_global(a, split))


def donate_state() -> bool:
    """Whether the trainers' jitted steps donate their state (its buffers become the new state's): on accelerators,
    where it halves the state's memory (MINT-4B), not on XLA:CPU, where it only costs time: there the donated step
    of `mint30m_sim` holds 327 copies against 208 (the finite-step guard `keep_if_finite` reads the old state that the
    outputs overwrite; 211 without the guard) and took 62 ms against 45 ms; the tokenizer's 38 against 40 ms (2-core
    AMD EPYC, family 26 model 2, 2026-12-25, `benchmarks/quickstart_stages.py --donation`)."""
    return jax.default_backend() != "cpu"


def host_to_global(tree, shardings):
    """Host values (equal on every process) -> arrays laid out by `shardings` (a matching tree): each
    process writes only its own shards, so no process ever holds another's devices' data on device."""

    if jax.process_count() == 1:
        return jax.device_put(tree, shardings)

    def leaf(x, s):
        x = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(x.shape, s, lambda idx: x[idx])

    return jax.tree.map(leaf, tree, shardings)


def rows_to_global(tree, sharding):
    """Each process's rows of a batch (its `Loader` share) -> one global batch laid out by `sharding`."""

    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)
    return to_global_batch(tree, sharding)


def save_train_state(mgr, state, assets: dict, *, extra: dict | None = None, wait: bool = False) -> int:
    """Save `state` as one checkpoint step: item `params` = its EMA params (what inference loads; the
    params themselves for a run without EMA), `train_state` = the rest (for --resume), `assets` (JSON),
    plus `extra` named param trees."""

    step = int(jax.device_get(state["step"]))
    train_state = {k: v for k, v in state.items() if k != "ema_params"}
    items = {
        "params": ocp.args.StandardSave(state.get("ema_params", state["params"])),
        "train_state": ocp.args.StandardSave(train_state),
        "assets": ocp.args.JsonSave(assets),
    }
    items.update({k: ocp.args.StandardSave(v) for k, v in (extra or {}).items()})
    mgr.save(step, args=ocp.args.Composite(**items), force=True)
    if wait:
        mgr.wait_until_finished()
    return step


def restore_train_state(mgr, target: dict, step: int):
    """The inverse of `save_train_state` for an abstract (`jax.eval_shape`) state `target`, as host numpy
    arrays: the caller places them (`put_state`: one device, replicated, or FSDP shards, so a 4B state is
    never put whole on one device first)."""

    target = dict(target)
    ema_target = target.pop("ema_params", None)
    np_like = lambda t: jax.tree_util.tree_map(lambda s: np.zeros(s.shape, s.dtype), t)  # noqa: E731
    items = {"train_state": ocp.args.StandardRestore(np_like(target))}
    if ema_target is not None:
        items["params"] = ocp.args.StandardRestore(np_like(ema_target))
    try:
        r = mgr.restore(step, args=ocp.args.Composite(**items))
    except Exception as e:  # orbax raises many types for a mismatched or damaged checkpoint
        raise TrainError(
            f"{mgr.directory}/{step}: cannot restore the train state for this config ({type(e).__name__}: {e})"
        ) from None
    state = dict(r["train_state"])
    if ema_target is not None:
        state["ema_params"] = r["params"]
    return state


# ------------------------------------------------------------------------------ step guards
def keep_if_finite(old: dict, new: dict, loss, grad_norm):
    """`new` where the loss and the gradient norm are finite, else `old` with only `step` and `rng` advanced:
    a NaN/inf step never reaches the parameters, optimizer or EMA state (an elementwise select that XLA
    fuses into the update). Returns (state, nonfinite: 1.0 for a dropped step, else 0.0)."""

    ok = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
    kept = {
        k: (v if k in ("step", "rng") else jax.tree.map(lambda n, o: jnp.where(ok, n, o), v, old[k]))
        for k, v in new.items()
    }
    return kept, 1.0 - ok.astype(jnp.float32)


def check_finite(rec: dict | None, step: int, on_nonfinite: str, last_saved: int | None) -> None:
    """At a log line: stop (`on_nonfinite='stop'`) or warn ('skip') when steps of the interval were dropped."""
    if not rec or not rec.get("nonfinite"):
        return
    if on_nonfinite == "skip":
        print(
            f"mint: warning: non-finite loss/gradients in {rec['nonfinite']:.0%} of the steps before {step}: "
            "those updates were skipped"
        )
        return
    raise TrainError(
        f"non-finite loss or gradients in the steps up to {step} (their updates were dropped); stopping. "
        f"The last checkpoint is step {last_saved}"
        + (" (none yet)" if last_saved is None else "")
        + ". Lower the learning rate, check the data (`mint data inspect`), or set the optimiser's "
        "on_nonfinite='skip'"
    )


class Preemption:
    """SIGTERM (preemption, a SLURM time limit, `kill`) -> the loop finishes its step, writes a checkpoint and
    returns normally (exit status 0); `--resume` continues. `stop(step)` is asked after every step.

    One process: a Python SIGTERM handler (main thread only) sets the flag. Several processes: every one
    must stop at the *same* step (the checkpoint is a collective write, and a process that stepped on alone
    would wait forever in the step's all-reduce), so JAX's preemption service decides instead
    (`multihost_utils.reached_preemption_sync_point`): its own handler catches SIGTERM on any process, the
    coordinator spreads the notice and picks the step after the furthest one, and all processes stop there.
    No Python handler then, as it would replace the service's."""

    def __enter__(self):

        self.requested, self._old, self._service = False, {}, False
        if jax.process_count() > 1:
            self._service = True  # stop() finds out (without private jax state) if the service is off
        elif threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM,):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, _frame):

        self.requested = True
        print(f"mint: {signal.Signals(signum).name} received: finishing the step, then checkpointing", flush=True)

    def stop(self, step: int) -> bool:
        if self._service and not self.requested:
            try:
                reached = multihost_utils.reached_preemption_sync_point(step)
            except RuntimeError as e:
                if "not been initialized" not in str(e):  # only "the service is off" is expected here
                    raise
                self._service = False
                print(
                    "mint: warning: JAX's preemption service is off (jax_enable_preemption_service); SIGTERM "
                    "will not stop this multi-process run at a common step",
                    flush=True,
                )
                return False
            if reached:
                self.requested = True
                print(
                    f"mint: preemption notice (SIGTERM on some process): every process stops at step {step}", flush=True
                )
        return self.requested

    def __exit__(self, *exc):

        for sig, h in self._old.items():
            signal.signal(sig, h)
        return False


def run_loop(
    state,
    step_fn,
    batches,
    *,
    start: int,
    steps: int,
    log,
    checkpoint_every: int,
    on_nonfinite: str,
    save,
    after_step=None,
    at_step_end=None,
):
    """The step loop both trainers share. `step_fn(state, batch) -> (state, metrics, batch_size)`;
    `save(state, step, wait=False) -> step` writes a checkpoint (data position included);
    `after_step(state, step)` runs after each step (evaluation), `at_step_end(step)` once the step is
    done, its periodic checkpoint started (the test hook `lifecycle.signal_at_step`). Checkpoints every
    `checkpoint_every` steps and at the last; a non-finite interval stops or warns (`check_finite`); SIGTERM
    finishes the step, checkpoints and returns (`preempted`); Ctrl-C checkpoints the last finished step,
    then re-raises. Returns (state, step, last logged record, preempted)."""
    step, last, saved = start, None, None
    try:
        with Preemption() as pre:
            while step < steps:
                batch = next(batches, None)
                if batch is None:
                    raise TrainError(f"the data stream ended after {step - start} steps (repeat is off?)")
                state, metrics, n = step_fn(state, batch)
                step += 1
                rec = log.step(step, metrics, batch_size=n)
                last = rec or last
                check_finite(rec, step, on_nonfinite, saved)
                if after_step is not None:
                    after_step(state, step)
                if step % checkpoint_every == 0 or step == steps:
                    saved = save(state, step)
                if at_step_end is not None:
                    at_step_end(step)
                if pre.stop(step):
                    if saved != step:
                        saved = save(state, step, wait=True)
                    print(f"mint: stopped at step {step} (checkpoint written); continue with --resume")
                    return state, step, last, True
            if pre.requested:  # a SIGTERM after the last step's check: its checkpoint is written, the run is not done
                print(
                    f"mint: SIGTERM received after step {step}'s stop check: its checkpoint is written; stopping "
                    "before the final evaluation (--resume runs it)",
                    flush=True,
                )
                return state, step, last, True
    except KeyboardInterrupt:
        if step > start and saved != step:
            print(f"mint: interrupted at step {step}; saving a checkpoint")
            try:
                save(state, step, wait=True)
            except Exception as e:  # e.g. interrupted inside a step whose input was donated
                print(
                    f"mint: could not save the interrupted state ({type(e).__name__}: {e}); "
                    f"the latest checkpoint is step {saved}"
                )
        raise
    return state, step, last, False


# ------------------------------------------------------------------------------ data position
DATA_STATE = "data_state"


def data_position_dir(workdir: pathlib.Path, step: int) -> pathlib.Path:
    """This process's saved data position at `step` (every process has its own streams)."""

    return pathlib.Path(workdir) / DATA_STATE / str(step) / f"process_{jax.process_index()}"


def save_data_position(workdir: pathlib.Path, step: int, it, keep_steps) -> None:
    """The data iterator's position at `step`, written *before* that step's checkpoint (so a complete
    checkpoint always has one); positions of steps no longer checkpointed are removed."""

    it.save(data_position_dir(workdir, step))
    kept = [int(s) for s in keep_steps]
    if not kept or not is_primary():
        return
    # only positions older than the oldest complete checkpoint go: a newer step's async save may still be
    # in flight and become the checkpoint a resume starts from
    for d in (pathlib.Path(workdir) / DATA_STATE).iterdir():
        if d.name.isdigit() and int(d.name) < min(kept):
            shutil.rmtree(d, ignore_errors=True)


def resume_data_position(workdir: pathlib.Path, start: int, it) -> bool:
    """Restore the position saved with checkpoint `start`; False (and a note) when there is none."""
    d = data_position_dir(workdir, start)
    if not d.exists():
        print(f"mint: no saved data position for step {start} ({d}): the stream is re-seeded, not continued")
        return False
    it.restore(d)
    return True
