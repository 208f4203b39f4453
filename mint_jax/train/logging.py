"""Training logs: a tqdm bar with ETA, one summary line per log interval, TensorBoard, JSON lines.

    log = TrainLogger(workdir, total_steps=N, start_step=s, log_every=100)
    for step in ...:
        metrics = train_step(...)               # device scalars; nothing is fetched per step
        log.step(step + 1, metrics, batch_size=B)
    log.close()

Every `log_every` steps (and at the last one) the metrics of the interval are fetched and averaged,
then written to `WORKDIR/tb` (TensorBoard scalars, through TensorFlow's `tf.summary.write`; the
tensorboard package is not needed to write them), appended to
`WORKDIR/metrics.jsonl` (one JSON object per interval, key `step` = steps done), and printed as
one line. Throughput (chunks/s) is measured between log points after blocking on the interval's
results, and the very first step (which compiles) is excluded from it and from the ETA.

Optionally (`wandb='offline'` or `'online'`; `mint train ... --wandb MODE` or `MINT_WANDB=MODE`) the same
records go to Weights & Biases, run files under `WORKDIR/wandb` (offline runs: `wandb sync WORKDIR/wandb/
offline-run-*` later). The W&B run id is kept in `WORKDIR/wandb_run_id`, so `--resume` continues the
same W&B run. Project: `$WANDB_PROJECT` (default `mint_jax`). Needs `pip install wandb`.
"""

from __future__ import annotations

import json
import os
import pathlib
import secrets
import sys
import time

import jax
import numpy as np

from mint_jax.errors import ConfigError

# Keys printed in the one-line summary (when present), in this order; all keys go to TB/JSON.
_SUMMARY_KEYS = ("total", "rec", "l2", "vq", "spectral", "acc_all", "grad_norm", "lr", "usage_all", "mfu")


def _fmt(v: float) -> str:
    a = abs(v)
    return f"{v:.3e}" if (a and (a < 1e-3 or a >= 1e4)) else f"{v:.4f}"


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class TrainLogger:
    """`writes=False` (every process but 0 of a multi-process run): the same averages are computed and
    returned, nothing is written or printed."""

    def __init__(
        self,
        workdir,
        *,
        total_steps: int,
        start_step: int = 0,
        log_every: int = 100,
        progress: bool = True,
        tensorboard: bool = True,
        unit: str = "chunks",
        writes: bool = True,
        flops_per_item: float | None = None,
        peak_flops: float | None = None,
        wandb: str | None = None,
        run_name: str | None = None,
        run_config: dict | None = None,
    ):
        from tqdm.auto import tqdm

        self.writes = writes
        # model FLOPs of one training item (train/flops.py) and the devices' total peak: `mfu` in the records
        self.flops_per_item, self.peak_flops = flops_per_item, peak_flops
        progress, tensorboard = progress and writes, tensorboard and writes

        self.workdir = pathlib.Path(workdir)
        self.total, self.start, self.every, self.unit = total_steps, start_step, max(1, log_every), unit
        self._pending: list[dict] = []
        self._items = 0  # chunks since the timer started
        self._t0 = None  # timer start: end of the first (compiling) step
        self._timed_from = None  # step at which the timer started
        self._last_line = None
        self._json = open(self.workdir / "metrics.jsonl", "a") if writes else None
        self._writer = None
        if tensorboard:
            from mint_jax.data._tf import tf

            self._tf = tf
            self._writer = tf.summary.create_file_writer(str(self.workdir / "tb"))
            # `tf.summary.scalar` needs the tensorboard package; the core `write` op with the scalars
            # plugin's metadata makes the same events (TensorBoard shows them as scalars).
            plugin = tf.compat.v1.SummaryMetadata.PluginData(plugin_name="scalars")
            self._scalar_md = tf.compat.v1.SummaryMetadata(plugin_data=plugin).SerializeToString()
        self._wandb = _wandb_run(self.workdir, wandb, run_name, run_config) if writes else None
        self._bar = tqdm(
            total=total_steps,
            initial=start_step,
            desc="train",
            unit="step",
            disable=not progress,
            dynamic_ncols=True,
            file=sys.stderr,
        )

    # ------------------------------------------------------------------
    def step(self, step: int, metrics: dict, *, batch_size: int) -> dict | None:
        """Record the metrics of the step that brought the count to `step`; returns the averaged
        interval (a dict) when a log line was written, else None."""
        self._pending.append(metrics)
        if self._t0 is None:
            # first step of this run: block once (compilation), then start the clock
            jax.block_until_ready(metrics)
            self._t0, self._timed_from = time.perf_counter(), step
        else:
            self._items += batch_size
        self._bar.update(1)
        if step % self.every == 0 or step == self.total:
            return self._flush(step)
        return None

    def write(self, line: str) -> None:
        """Print a line above the progress bar."""
        if self.writes:
            self._bar.write(line, file=sys.stderr)

    def throughput(self) -> float | None:
        """Chunks per second since the end of the first step (None before two steps)."""
        if self._t0 is None or self._items == 0:
            return None
        return self._items / max(time.perf_counter() - self._t0, 1e-9)

    def _flush(self, step: int) -> dict:
        fetched = jax.device_get(self._pending)  # blocks until the interval's steps are done
        self._pending = []
        keys = fetched[-1].keys()
        avg = {k: float(np.mean([np.asarray(m[k], np.float64) for m in fetched])) for k in keys}
        tput = self.throughput()
        rec = {"step": int(step), **avg}
        if tput is not None:
            rec["chunks_per_s"] = tput
            if self.flops_per_item and self.peak_flops:
                rec["mfu"] = tput * self.flops_per_item / self.peak_flops
        if self._json is not None:
            self._json.write(json.dumps(rec) + "\n")
            self._json.flush()
        if self._writer is not None:
            with self._writer.as_default():
                for k, v in rec.items():
                    if k != "step":
                        self._tf.summary.write(
                            k, self._tf.constant(v, self._tf.float32), step=step, metadata=self._scalar_md
                        )
            self._writer.flush()
        if self._wandb is not None:
            self._wandb.log({k: v for k, v in rec.items() if k != "step"}, step=int(step))
        parts = [f"step {step}/{self.total}"]
        parts += [f"{k} {_fmt(avg[k])}" for k in _SUMMARY_KEYS if k in avg]
        if tput is not None:
            per_step = (time.perf_counter() - self._t0) / max(step - self._timed_from, 1)
            left = (self.total - step) * per_step
            parts += [f"{tput:,.0f} {self.unit}/s", f"ETA {_hms(left)}"]
        line = " | ".join(parts)
        self._last_line = line
        if self.writes:
            self._bar.write(line, file=sys.stderr)
        if tput is not None:
            self._bar.set_postfix_str(f"{tput:,.0f} {self.unit}/s, loss {_fmt(avg.get('total', float('nan')))}")
        return rec

    def close(self):
        if self._pending:
            self._flush(self._bar.n)
        self._bar.close()
        if self._json is not None:
            self._json.close()
        if self._writer is not None:
            self._writer.close()
        if self._wandb is not None:
            self._wandb.finish()
            self._wandb = None


WANDB_MODES = ("off", "offline", "online")


def _wandb_run(workdir: pathlib.Path, mode: str | None, name: str | None, config: dict | None):
    """A W&B run for `mode` ('offline' / 'online'; None / 'off': no run), resumed by the id kept in the
    workdir."""

    mode = mode or os.environ.get("MINT_WANDB") or "off"
    if mode not in WANDB_MODES:
        raise ConfigError(f"W&B mode must be one of {WANDB_MODES} (--wandb / $MINT_WANDB), got {mode!r}")
    if mode == "off":
        return None
    try:
        import wandb
    except ImportError:
        raise ConfigError(f"--wandb {mode} needs the wandb package: pip install wandb") from None
    id_file = workdir / "wandb_run_id"
    run_id = id_file.read_text().strip() if id_file.exists() else secrets.token_hex(4)
    id_file.write_text(run_id + "\n")
    return wandb.init(
        project=os.environ.get("WANDB_PROJECT", "mint_jax"),
        dir=str(workdir),
        mode=mode,
        id=run_id,
        name=name,
        config=config,
        resume="allow",
    )
