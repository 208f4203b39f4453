"""MetaWorld (metaworld 3.1.1) client, run in `.venv-metaworld` by file path (`mint_jax/eval/remote.py`'s protocol):
it imports only the standard library, numpy, openpi_client and metaworld, and prints one JSON object per line.

    python metaworld_client.py tasks
    python metaworld_client.py demos --tasks reach-v3 push-v3 --episodes 50 --seed 0 --out DIR [--image-size 128]
    python metaworld_client.py eval --server ws://127.0.0.1:PORT --tasks reach-v3 --episodes 50 --replan-every 4

Initial configurations: MetaWorld's own. `MT1(task, seed=B)` draws 50 object/goal configurations ("train tasks"),
episode i runs on configuration i % 50. `--bench-seed` sets B (default: the seed for `demos`, 1000 + seed for `eval`,
so evaluation runs on other draws than the demonstrations). The observation is MetaWorld's 39-D state (MT
benchmarks: the goal position visible); the action 4-D [dx, dy, dz, grab effort] in [-1, 1] (effort -1 = open,
+1 = close; the experts also send 0 and 0.6-0.9 in some tasks), clipped to [-1, 1] as the environment does.
Success is MetaWorld's `info["success"]`; an episode ends at its first success or after `max_path_length` (500) steps.

demos: each task's scripted expert (`metaworld.policies.ENV_POLICY_MAP`), recorded until `--settle` steps after its
first success; DIR/<task>.npz holds every episode (successful or not): state (N, 39) float32, action (N, 4) float32,
lengths (E,), success (E,) bool, config (E,) configuration index, instruction str, [image (N, S, S, 3) uint8].
eval: openpi's `WebsocketClientPolicy` + `ActionChunkBroker(action_horizon=replan_every)`; the first request of an
episode carries `reset: true`; observations in the server's `generic` layout: {"state", "prompt"[, "images"]}.

Events: {"type": "tasks", "mt10": [...], "mt50": [...]}, {"type": "metadata", ...} (eval: the server's),
{"type": "episode", "task", "trial", "success", "steps", "config", "instruction"}, {"type": "error", "message"}.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")
warnings.filterwarnings("ignore")  # gymnasium's and metaworld's deprecation noise goes nowhere useful on stdout

import metaworld  # noqa: E402
import numpy as np  # noqa: E402
from metaworld import env_dict  # noqa: E402
from metaworld.policies import ENV_POLICY_MAP  # noqa: E402
from openpi_client.action_chunk_broker import ActionChunkBroker  # noqa: E402
from openpi_client.websocket_client_policy import WebsocketClientPolicy  # noqa: E402

MAX_STEPS = 500  # SawyerXYZEnv.max_path_length
CONFIGS = 50  # configurations one MT1 benchmark draws per task


def emit(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def fail(message: str) -> None:
    emit({"type": "error", "message": message})
    sys.exit(2)


def instruction(task: str) -> str:
    """'pick-place-wall-v3' -> 'pick place wall' (the task name, readable)."""
    return task.removesuffix("-v3").replace("-", " ")


def check_tasks(tasks: list[str]) -> None:
    unknown = [t for t in tasks if t not in metaworld.MT1.ENV_NAMES]
    if unknown:
        fail(f"unknown MetaWorld task(s) {unknown} (known: {', '.join(sorted(metaworld.MT1.ENV_NAMES))})")


class Task:
    """One task's environment on its `CONFIGS` configurations (`MT1(task, seed=bench_seed)`)."""

    def __init__(self, name: str, bench_seed: int, image_size: int = 0, camera: str = "corner2"):
        self.name, self.image_size, self.camera = name, image_size, camera
        self.bench = metaworld.MT1(name, seed=bench_seed)
        kw = (
            dict(render_mode="rgb_array", camera_name=camera, width=image_size, height=image_size) if image_size else {}
        )
        self.env = self.bench.train_classes[name](**kw)

    def reset(self, trial: int) -> tuple[np.ndarray, int]:
        config = trial % len(self.bench.train_tasks)
        self.env.set_task(self.bench.train_tasks[config])
        obs, _ = self.env.reset()
        return np.asarray(obs, np.float32), config

    def step(self, action) -> tuple[np.ndarray, bool, bool]:
        obs, _reward, _terminated, truncated, info = self.env.step(np.clip(np.asarray(action, np.float64), -1, 1))
        return np.asarray(obs, np.float32), bool(info["success"]), bool(truncated)

    def render(self) -> np.ndarray:
        img = self.env.render()
        if self.camera == "corner2":  # this camera renders upside down and mirrored (as LeRobot flips it)
            img = np.flip(img, (0, 1))
        return np.ascontiguousarray(img, dtype=np.uint8)


# ------------------------------------------------------------------ demos
def expert_episode(task: Task, trial: int, settle: int) -> dict:
    expert = ENV_POLICY_MAP[task.name]()
    obs, config = task.reset(trial)
    states, actions, images, first = [], [], [], None
    for t in range(MAX_STEPS):
        action = np.clip(expert.get_action(obs.astype(np.float64)), -1, 1).astype(np.float32)
        states.append(obs)
        actions.append(action)
        if task.image_size:
            images.append(task.render())
        obs, success, truncated = task.step(action)
        if success and first is None:
            first = t
        if (first is not None and t >= first + settle) or truncated:
            break
    ep = {"state": np.stack(states), "action": np.stack(actions), "success": first is not None, "config": config}
    if task.image_size:
        ep["image"] = np.stack(images)
    return ep


def save_demos(path: pathlib.Path, name: str, episodes: list[dict]) -> None:
    arrays = {
        k: np.concatenate([e[k] for e in episodes])
        for k in ("state", "action") + (("image",) * ("image" in episodes[0]))
    }
    arrays.update(
        lengths=np.array([len(e["action"]) for e in episodes], np.int32),
        success=np.array([e["success"] for e in episodes], bool),
        config=np.array([e["config"] for e in episodes], np.int32),
        instruction=np.array(instruction(name)),
    )
    tmp = path / f".{name}.tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path / f"{name}.npz")


def cmd_demos(args) -> None:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    bench_seed = args.seed if args.bench_seed is None else args.bench_seed
    for name in args.tasks:
        task, episodes = Task(name, bench_seed, args.image_size, args.camera), []
        for trial in range(args.episodes):
            t0 = time.perf_counter()
            ep = expert_episode(task, trial, args.settle)
            episodes.append(ep)
            emit(
                {
                    "type": "episode",
                    "task": name,
                    "trial": trial,
                    "success": ep["success"],
                    "steps": len(ep["action"]),
                    "config": ep["config"],
                    "seconds": time.perf_counter() - t0,
                }
            )
        save_demos(out, name, episodes)


# ------------------------------------------------------------------ eval
def policy_episode(task: Task, broker, trial: int, max_steps: int) -> tuple[bool, int, int]:
    obs, config = task.reset(trial)
    broker.reset()
    prompt = instruction(task.name)
    for t in range(max_steps):
        request = {"state": obs, "prompt": prompt}
        if task.image_size:
            request["images"] = {"primary": task.render()}
        if t == 0:
            request["reset"] = True  # openpi_client's reset() sends nothing: the server's ensembler starts afresh
        action = np.asarray(broker.infer(request)["actions"], np.float32)
        if action.shape != (4,):
            fail(f"the server sent an action of shape {action.shape}, MetaWorld takes (4,)")
        obs, success, truncated = task.step(action)
        if success:
            return True, t + 1, config
        if truncated:
            break
    return False, t + 1, config


def cmd_eval(args) -> None:
    host = args.server
    client = WebsocketClientPolicy(host=host)
    emit({"type": "metadata", **{k: v for k, v in client.get_server_metadata().items() if _jsonable(v)}})
    broker = ActionChunkBroker(client, action_horizon=args.replan_every)
    bench_seed = 1000 + args.seed if args.bench_seed is None else args.bench_seed
    for name in args.tasks:
        task = Task(name, bench_seed, args.image_size, args.camera)
        for trial in range(args.episodes):
            t0 = time.perf_counter()
            success, steps, config = policy_episode(task, broker, trial, args.max_steps)
            emit(
                {
                    "type": "episode",
                    "task": name,
                    "trial": trial,
                    "success": success,
                    "steps": steps,
                    "config": config,
                    "instruction": instruction(name),
                    "seconds": time.perf_counter() - t0,
                }
            )


def _jsonable(v) -> bool:
    try:
        json.dumps(v)
        return True
    except TypeError:
        return False


def cmd_tasks(args) -> None:
    # the dicts `metaworld.MT10()` / `MT50()` take their classes from (building them would draw 50 goals per task)
    emit({"type": "tasks", "mt10": list(env_dict.MT10_V3), "mt50": list(env_dict.MT50_V3)})


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True)
    sub.add_parser("tasks").set_defaults(func=cmd_tasks)
    for mode, func in (("demos", cmd_demos), ("eval", cmd_eval)):
        q = sub.add_parser(mode)
        q.add_argument("--tasks", nargs="+", required=True)
        q.add_argument("--episodes", type=int, required=True)
        q.add_argument("--seed", type=int, default=0)
        q.add_argument("--bench-seed", type=int, default=None)
        q.add_argument("--image-size", type=int, default=0, help="render the camera at SxS (0: state only)")
        q.add_argument("--camera", default="corner2")
        q.set_defaults(func=func)
        if mode == "demos":
            q.add_argument("--out", required=True)
            q.add_argument("--settle", type=int, default=4, help="steps recorded after the first success")
        else:
            q.add_argument("--server", required=True, help="ws://HOST:PORT")
            q.add_argument("--replan-every", type=int, default=4)
            q.add_argument("--max-steps", type=int, default=MAX_STEPS)
    args = p.parse_args(argv)
    if args.mode != "tasks":
        check_tasks(args.tasks)
        if args.episodes < 1:
            fail(f"--episodes must be >= 1, got {args.episodes}")
    args.func(args)


if __name__ == "__main__":
    main()
