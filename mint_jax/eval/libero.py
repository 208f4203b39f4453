"""LIBERO in closed loop (`mint eval libero`): the checkpoint is served in this process (`eval/remote.py`), the
real LIBERO simulation runs in `.venv-libero` (`make libero-env`) as `clients/libero_client.py`, whose module
docstring states the protocol (openpi's LIBERO example, as the MINT authors evaluate: fixed init states, 10
settling steps, images rotated 180 degrees and padded to the policy's size, state = eef position + axis-angle
+ gripper qpos, per-suite step limits, the benchmark's own goal check).

    cfg = LiberoConfig(suite="libero_spatial", trials=50, replan_every=4)
    check_policy(policy)                                   # before any simulation: 7-D actions, LIBERO's cameras/state
    results = evaluate(policy, cfg, out="runs/libero")     # results.json, success.png, videos/

One-shot intent injection (`inject_demos`: a LIBERO dataset, RLDS or LeRobot, e.g. libero_90_no_noops for the
paper's held-out LIVING ROOM scenes): per task, the `inject_episode`-th demonstration of its instruction is
tokenised here with the checkpoint's SDAT (`policy/injection.py`, strategy 'time': the chunk from the demo's
step t, held at its last step), and the client sends the s1 tokens of step t with every request
(`inject_tokens`), so each planned chunk keeps the demo's intent and generates the finer scales (the MJX
evaluator's `--inject`).

Writes under `out`: results.json (success per task and for the suite with 95% Wilson intervals, the settings,
timing, the checkpoint's step, the simulator's versions), success.png, videos/ (mp4 of the first `video`
episodes: agent view | wrist view, upright; GIFs where the client had no imageio).

Measured on a 2-core AMD EPYC without a GPU (EGL on Mesa's llvmpipe), beside other work, 2026-12-23, with
a random-weight `mint30m_dummy` through the server (tests/test_libero.py): 0.84 s per policy step at load ~3
(env.step 0.82 s, a request's round trip 52 ms every 4 steps), 1.27 s at load ~4.5; env creation 9-21 s, a hard
reset 8-16 s per episode. At those rates a whole suite, every episode to its step limit, would take ~28 h
(libero_spatial: 500 x (220 x 0.84 s + ~20 s of reset and settling)) to ~63 h (libero_10) on this CPU: evaluate
on a machine whose GPU renders (EGL), or with many cores.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

from mint_jax.data.standardize import to_dataset_actions
from mint_jax.errors import ConfigError
from mint_jax.eval import remote
from mint_jax.eval.report import plot_success
from mint_jax.files import atomic_write_bytes
from mint_jax.policy.api import Policy
from mint_jax.policy.injection import IntentInjector
from mint_jax.serve.adapters import LiberoAdapter, ObservationSpec
from mint_jax.sim import render

CLIENT = remote.CLIENTS / "libero_client.py"
# suite -> (tasks, policy steps per episode): openpi's limits, the longest training demo plus a margin
SUITES = {
    "libero_spatial": (10, 220),
    "libero_object": (10, 280),
    "libero_goal": (10, 300),
    "libero_10": (10, 520),
    "libero_90": (90, 400),
}
INIT_STATES = 50  # fixed init states per task in every standard suite (the trials' start states)
STATE_DIM, ACTION_DIM = 8, 7  # eef pos 3 + axis-angle 3 + gripper qpos 2; OSC delta 6 + gripper
EPISODE_FIELDS = (
    *("task_id", "trial", "success", "steps", "requests", "wall_s", "reset_s"),
    *("step_ms", "env_step_ms", "request_ms", "injected"),
)


@dataclasses.dataclass(frozen=True)
class LiberoConfig:
    suite: str
    tasks: tuple[int, ...] | None = None  # None: every task of the suite
    trials: int = 50  # per task: init states 0..trials-1
    replan_every: int = 4  # actions executed per chunk (MINT's evaluation: 4; openpi's: 5)
    seed: int = 7  # env.seed and the server's sampling seed (openpi's default 7)
    video: int = 0  # record the first N episodes
    max_steps: int | None = None  # None: the suite's limit
    ensemble: str = "intent"
    wait_steps: int = 10
    resolution: int = 256  # render size (LIBERO's training data: 256)
    soft_reset: bool = False  # True: env.reset() without re-loading the model (13 s less per episode on CPU)
    timeout_s: float | None = None  # each client run
    workers: int = 1  # simulator clients at once against the one server (`work_plan`)
    inject_demos: str | None = None  # a LIBERO dataset whose demonstrations' intent tokens are injected
    inject_episode: int = 0  # which demonstration of each instruction (in the dataset's reading order)

    def __post_init__(self):
        if self.suite not in SUITES:
            raise ConfigError(f"unknown LIBERO suite '{self.suite}' (known: {', '.join(SUITES)})")
        n = SUITES[self.suite][0]
        bad = [t for t in self.tasks or () if not 0 <= t < n]
        if bad:
            raise ConfigError(f"task(s) {bad} not in {self.suite}, which has tasks 0..{n - 1}")
        if not 1 <= self.trials <= INIT_STATES:
            raise ConfigError(f"--trials {self.trials} must be in 1..{INIT_STATES} (the init states per task)")
        for name in ("replan_every", "max_steps", "resolution"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ConfigError(f"{name} must be >= 1, got {v}")
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.video < 0 or self.wait_steps < 0:
            raise ConfigError(f"video and wait_steps must be >= 0, got {self.video}, {self.wait_steps}")
        if self.inject_episode < 0:
            raise ConfigError(f"--inject-episode must be >= 0, got {self.inject_episode}")
        if self.inject_episode and self.inject_demos is None:
            raise ConfigError("--inject-episode needs --inject-demos")

    @property
    def task_ids(self) -> tuple[int, ...]:
        return tuple(range(SUITES[self.suite][0])) if self.tasks is None else tuple(self.tasks)

    @property
    def steps(self) -> int:
        return SUITES[self.suite][1] if self.max_steps is None else self.max_steps


def check_policy(policy: Policy) -> None:
    """A policy LIBERO can drive: 7-D actions, cameras among agent view / wrist, a state of LIBERO's 8 values
    (or none); each a one-line `ConfigError`."""
    a = policy.sdat_cfg.action_dim
    if a != ACTION_DIM:
        raise ConfigError(f"the checkpoint's actions have {a} dimensions; LIBERO takes {ACTION_DIM} (6 OSC + gripper)")
    spec = ObservationSpec.of(policy)
    LiberoAdapter(spec)  # cameras other than primary / wrist: ConfigError naming them
    n = spec.state_dim
    if n and (n != STATE_DIM if spec.state_exact else n < STATE_DIM):
        raise ConfigError(
            f"the checkpoint's state has {n} dimensions; LIBERO sends {STATE_DIM} "
            "(eef position 3 + axis-angle 3 + gripper qpos 2)"
        )


def work_plan(cfg: LiberoConfig) -> list[list[tuple[tuple[int, ...], int, int]]]:
    """The clients' shares: per worker, its pieces (tasks, first trial, trials), each one client run (one env per
    task). With at least as many tasks as workers, worker i takes tasks i, i + W, ... whole; with fewer, each
    task's trials are cut into ceil(W / tasks) contiguous ranges, dealt out in turn. Every (task, trial) once."""
    tasks, w = cfg.task_ids, min(cfg.workers, len(cfg.task_ids) * cfg.trials)
    if len(tasks) >= w:
        return [[(tasks[i::w], 0, cfg.trials)] for i in range(w)]
    cuts = -(-w // len(tasks))
    bounds = np.linspace(0, cfg.trials, min(cuts, cfg.trials) + 1).round().astype(int)
    pieces = [((t,), int(a), int(b - a)) for t in tasks for a, b in zip(bounds[:-1], bounds[1:])]
    return [pieces[i::w] for i in range(w)]


def client_args(
    cfg: LiberoConfig, url: str, video_dir: pathlib.Path, piece=None, video=None, inject_file=None
) -> list[str]:
    tasks, first, trials = piece or (cfg.task_ids, 0, cfg.trials)
    args = ["--server", url, "--suite", cfg.suite, "--tasks", *map(str, tasks), "--first-trial", first]
    args += ["--trials", trials, "--replan-every", cfg.replan_every, "--max-steps", cfg.steps]
    args += ["--wait-steps", cfg.wait_steps, "--seed", cfg.seed, "--resolution", cfg.resolution]
    args += ["--video", cfg.video if video is None else video, "--video-dir", video_dir]
    args += ["--inject-tokens", inject_file] if inject_file else []
    return [str(a) for a in args] + (["--soft-reset"] if cfg.soft_reset else [])


def instruction_key(text: str) -> str:
    """How an instruction is matched between a dataset and LIBERO's tasks (the client's own copy: `norm_instruction`):
    lower case, single spaces, no trailing period."""
    return " ".join(str(text).lower().split()).rstrip(".")


def demo_intents(policy: Policy, dataset, *, episode: int = 0, progress: bool = False) -> dict[str, np.ndarray]:
    """{instruction key: (T, n_1) int32}: for every instruction of `dataset` (a path or `DatasetSpec`), the s1 tokens
    per start step of its `episode`-th demonstration (reading order), through the policy's SDAT. Instructions with
    fewer demonstrations are left out."""
    from mint_jax.data.dataset import canonical_episodes, iterate_numpy, open_dataset  # TensorFlow: only here

    ds = open_dataset(dataset)
    seen: dict[str, int] = {}
    out: dict[str, np.ndarray] = {}
    for ep in iterate_numpy(canonical_episodes(ds, with_images=False), ds.source.files, ds.source.directory):
        if not len(ep["actions"]):
            continue
        key = instruction_key(ep["language"][0].decode())
        n = seen[key] = seen.get(key, -1) + 1
        if n == episode:
            actions = to_dataset_actions(np.asarray(ep["actions"], np.float32), ds.layout)
            out[key] = np.asarray(IntentInjector.from_demo(policy, actions).tokens[0], np.int32)
            if progress:
                print(f"mint: intent tokens of {key!r} ({len(actions)} steps)", file=sys.stderr)
    if not out:
        raise ConfigError(
            f"{ds.source.directory}: no instruction has a demonstration number {episode} (--inject-episode counts "
            f"from 0; the most demonstrations of one instruction: {max(seen.values(), default=-1) + 1})"
        )
    return out


def write_intents(intents: dict[str, np.ndarray], path: pathlib.Path) -> pathlib.Path:
    """The client's file (no pickle): instructions (N,) str, lengths (N,), tokens (sum T, n_1) int32 in order."""
    keys = sorted(intents)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        instructions=np.array(keys, dtype=str),
        lengths=np.array([len(intents[k]) for k in keys], np.int64),
        tokens=np.concatenate([intents[k] for k in keys]).astype(np.int32),
    )
    return path


class Progress:
    """One status line from the client's events: episodes done, success so far, seconds per step, ETA."""

    def __init__(self, cfg: LiberoConfig, stream=sys.stderr, enabled: bool = True):
        self.cfg, self.stream, self.enabled = cfg, stream, enabled
        self.total = len(cfg.task_ids) * cfg.trials
        self.done = self.successes = self.step = 0
        self.t0 = time.perf_counter()
        self.where = ""
        self.tty = enabled and hasattr(stream, "isatty") and stream.isatty()

    def __call__(self, event: dict) -> None:
        kind = event["type"]
        if kind == "task":
            self.t0 = self.t0 if self.done else time.perf_counter()  # ETA from the first env on
        elif kind == "progress":
            self.step, self.where = event["step"], f"task {event['task_id']} trial {event['trial']}"
        elif kind == "episode":
            self.done, self.step = self.done + 1, 0
            self.successes += bool(event["success"])
            self.where = f"task {event['task_id']} trial {event['trial']}"
        else:
            return
        if self.enabled and (self.tty or kind == "episode"):
            end = "" if self.tty and self.done < self.total else "\n"
            print(("\r" if self.tty else "") + self.line(), end=end, file=self.stream, flush=True)

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        frac = self.done + min(self.step / self.cfg.steps, 0.99)
        eta = elapsed / frac * (self.total - frac) if frac > 0 else float("nan")
        rate = f"{100 * self.successes / self.done:.1f}%" if self.done else "-"
        return (
            f"libero {self.cfg.suite} {self.where:>16s} | episodes {self.done}/{self.total}, success {rate} | "
            f"{_clock(elapsed)} elapsed, ETA {_clock(eta)}   "
        )


def _clock(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def _mean(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def assemble(events: list[dict], cfg: LiberoConfig, *, wall_s: float, serve_s: float, checkpoint=None) -> dict:
    """results.json's content from the client's events."""
    by_type: dict[str, list[dict]] = {}
    for e in events:
        by_type.setdefault(e["type"], []).append(e)
    episodes, tasks = by_type.get("episode", []), by_type.get("task", [])
    episodes = sorted(episodes, key=lambda e: (e["task_id"], e["trial"]))  # parallel clients finish in any order
    meta = (by_type.get("metadata") or [{}])[0]
    res = {"suite": cfg.suite, **remote.summarize(episodes, group_key="suite")}
    for e in episodes:
        res["tasks"][e["task"]].setdefault("task_id", e["task_id"])
    steps = sum(e["steps"] for e in episodes)
    server = meta.get("server", {})
    res["checkpoint"] = {
        "path": None if checkpoint is None else str(checkpoint),
        "step": server.get("checkpoint_step"),
        "policy": server.get("policy"),
    }
    res["config"] = {**dataclasses.asdict(cfg), "tasks": list(cfg.task_ids), "max_steps": cfg.steps}
    res["config"]["inject"] = cfg.inject_demos is not None
    res["server"] = server
    res["environment"] = meta.get("libero", {})
    res["timing"] = {
        "wall_s": wall_s,
        "serve_and_compile_s": serve_s,
        "env_create_s": _mean(t["env_create_s"] for t in tasks),
        "reset_s": _mean(e["reset_s"] for e in episodes),
        "step_ms": sum(e["step_ms"] * e["steps"] for e in episodes) / max(steps, 1),  # per policy step, all in
        "env_step_ms": sum(e["env_step_ms"] * e["steps"] for e in episodes) / max(steps, 1),
        "request_ms": _mean(e["request_ms"] for e in episodes),
        "episode_s": _mean(e["wall_s"] for e in episodes),
        "policy_steps": steps,
    }
    res["videos"] = [e["video"] for e in episodes if e.get("video")]
    res["episode_log"] = [{k: e.get(k) for k in EPISODE_FIELDS} for e in episodes]
    return res


def npz_to_gif(path: str) -> str:
    """A client's frame archive (no imageio there) -> a GIF beside it."""
    with np.load(path) as z:
        frames, fps = z["frames"], float(z["fps"])
    gif = str(pathlib.Path(path).with_suffix(".gif"))
    render.write_gif(gif, frames, fps=fps)
    return gif


def write_outputs(results: dict, out: pathlib.Path) -> dict:
    """success.png, GIFs for frame archives, then results.json (last: it marks a finished evaluation)."""
    out.mkdir(parents=True, exist_ok=True)
    results["videos"] = [npz_to_gif(v) if v.endswith(".npz") else v for v in results["videos"]]
    labels = [t["task_id"] for t in results["tasks"].values()]
    plot = plot_success(results, out / "success.png", f"LIBERO {results['suite']} (task id)", labels=labels)
    path = out / "results.json"
    atomic_write_bytes(path, json.dumps(results, indent=2).encode())
    return {"results": path, "plot": plot}


def evaluate(
    policy: Policy, cfg: LiberoConfig, out, *, progress: bool = True, checkpoint=None, source: dict | None = None
) -> dict:
    """Serve `policy`, run the LIBERO client over `cfg`'s tasks and trials, write the outputs; returns the
    results (results.json's content). `checkpoint` (its path) and `source` (its assets["source"]: preset, step)
    are recorded."""
    check_policy(policy)
    python = remote.env_python("libero")
    out = pathlib.Path(out)
    inject_file = None
    if cfg.inject_demos is not None:
        intents = demo_intents(policy, cfg.inject_demos, episode=cfg.inject_episode, progress=progress)
        inject_file = write_intents(intents, out / "inject_tokens.npz")
    t0 = time.perf_counter()
    with remote.served(
        policy,
        layout="libero",
        replan_every=cfg.replan_every,
        ensemble=cfg.ensemble,
        seed=cfg.seed,
        resize=False,
        source=source,
    ) as url:
        serve_s = time.perf_counter() - t0
        plan = work_plan(cfg)  # videos: the first `video` episodes of the first worker's first piece
        vid = out / "videos"
        arg_lists = [
            [
                client_args(cfg, url, vid, piece, cfg.video if (i, j) == (0, 0) else 0, inject_file)
                for j, piece in enumerate(w)
            ]
            for i, w in enumerate(plan)
        ]
        events = remote.run_clients(
            python, CLIENT, arg_lists, on_event=Progress(cfg, enabled=progress), timeout=cfg.timeout_s
        )
    results = assemble(events, cfg, wall_s=time.perf_counter() - t0, serve_s=serve_s, checkpoint=checkpoint)
    write_outputs(results, out)
    return results
