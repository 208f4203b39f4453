"""Recovery demonstrations: the policy drives, the scripted expert takes over (`mint sim demos --recovery-from`).

    eps, stats = collect_recovery(Policy.load("runs/quickstart/policy"), ["lift", "push"], 60, seed=3)
    write_demos(eps, "runs/quickstart/recovery")   # RLDS, read like any `mint sim demos` dataset

A cloned policy drifts off the demonstrations' states and has never seen the way back (compounding errors;
DAgger, Ross et al. 2011, answers with the expert's labels on the policy's own states). Here each episode runs in
the closed loop of `eval/mjx.py` (the policy planning, the intent ensemble, the controller) for a random number of
steps, the expert's phase tracked along (`EvalConfig.track_expert`); then the expert finishes the episode from the
state the policy reached (`sim/demos.finish`). The expert's part is kept as a demonstration when it succeeds within
the task's horizon, so every chunk label in it is the expert's own clean continuation -- unlike per-step noise
(DART, `--noise`), whose chunks answer perturbations the state does not show (docs/results.md, 2026-12-19).

Switch steps: uniform over the segment boundaries in [0, `max_switch` x the task's horizon). An env whose episode
ended under the policy before its switch is on a fresh episode by then (auto-reset); its demonstration starts
there. Physics: `impl` as `mint eval mjx`'s (MuJoCo C on a CPU)."""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.eval.mjx import EvalConfig, Evaluator
from mint_jax.sim import demos as sim_demos


def collect_recovery(
    policy,
    task_names,
    episodes_per_task: int,
    *,
    seed: int = 0,
    max_switch: float = 0.7,
    segment: int = 10,
    settle: int = 2,
    impl: str = "auto",
    progress: bool = True,
) -> tuple[list[sim_demos.Episode], dict]:
    """-> (successful expert continuations, {task: {'attempts', 'successes', 'mean_switch_step'}}). One batch of
    `len(task_names) * episodes_per_task` envs (the tasks dealt out in turn, as `mint eval mjx` does)."""
    if episodes_per_task < 1:
        raise ConfigError(f"recovery: episodes_per_task must be >= 1, got {episodes_per_task}")
    if not 0.0 < max_switch <= 1.0:
        raise ConfigError(f"recovery: max_switch must be in (0, 1] (a fraction of the horizon), got {max_switch}")
    n = len(task_names) * episodes_per_task
    cfg = EvalConfig(
        tasks=tuple(task_names),
        num_envs=n,
        episodes_per_task=episodes_per_task,
        segment=segment,
        seed=seed,
        impl=impl,
        env_batch=n,
        record_envs=0,
        track_expert=True,
    )
    ev = Evaluator(policy, cfg)
    env, seg_len = ev.env, cfg.steps_per_call
    tid = ev.task_of_env[:n]
    horizons = np.array([t.horizon for t in env.tasks])[tid]
    rng = np.random.default_rng(seed)
    switch = rng.integers(0, np.maximum(1, (max_switch * horizons) // seg_len).astype(int)) * seg_len  # (n,)
    t0 = time.time()
    carry, snaps = ev.init_carry(0), []
    for k in range(int(switch.max()) // seg_len + 1):
        snaps.append(jax.device_get(carry.env))  # the segment donates its carry: a host copy
        if k * seg_len < switch.max():
            carry = ev.segment(carry)
        if progress:
            sys.stderr.write(f"\r[recovery] policy: step {k * seg_len}/{int(switch.max())}")
            sys.stderr.flush()
    pick = switch // seg_len
    start = jax.tree.map(lambda *xs: np.stack(xs)[pick, np.arange(n)], *snaps)
    start = jax.device_put(start, jax.devices()[0])
    t_start = np.asarray(start.info["t"])
    seg = sim_demos.segment_fn(env, segment)
    keys = jax.device_put(jax.random.split(jax.random.PRNGKey(seed), n), jax.devices()[0])
    stats = {t.name: {"attempts": 0, "successes": 0} for t in env.tasks}
    if progress:
        sys.stderr.write("\r[recovery] expert: finishing the episodes" + " " * 20)
        sys.stderr.flush()
    eps = sim_demos.finish(env, seg, start, tid, keys, segment=segment, settle=settle, stats=stats, t_start=t_start)
    for i, t in enumerate(env.tasks):
        stats[t.name]["mean_switch_step"] = float(t_start[tid == i].mean())
    if progress:
        sys.stderr.write(f"\r[recovery] {len(eps)}/{n} expert continuations succeeded in {time.time() - t0:.0f} s\n")
    return eps, stats
