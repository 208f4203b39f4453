"""MetaWorld (metaworld 3.1.1, in `.venv-metaworld`) from the main environment: expert demonstrations as RLDS, and
closed-loop evaluation of a checkpoint through the policy server (`eval/remote.py`, `clients/metaworld_client.py`).

    tasks = resolve_tasks(["mt10"])                                     # or "mt50", or task names "reach-v3" ...
    stats = collect_demos(tasks, 50, out_npz="runs/mw/npz", seed=0)     # the client's scripted experts -> .npz per task
    write_demos(read_npz(tasks, "runs/mw/npz")[0], "runs/mw/demos")     # successful episodes -> RLDS (layout metaworld)
    results = evaluate(policy, tasks, episodes=50, replan_every=4, seed=0, out="runs/mw/eval")

The RLDS schema (`data/standardize.py: METAWORLD`, detected automatically): steps/observation/state (39,) float32
(MetaWorld's observation: hand position, gripper opening, two objects' pose, the previous frame, the goal),
[steps/observation/image (S, S, 3) uint8 jpeg: the corner2 camera], steps/action (4,) float32 = MetaWorld's own
[dx, dy, dz, grab effort] in [-1, 1] (effort -1 = open, +1 = close; the data layer maps it to the canonical
gripper g = (1 - effort) / 2, 1 = open), steps/language_instruction = the task name made readable ("pick place"),
episode_metadata/{file_path, task}.

Results are reported like the paper's Table 1 by the difficulty groups of Seo et al. 2022 (`GROUPS`), with the
average over the four groups (the paper's "Avg.": 82.1 / 72.4 / 58.3 / 56.0 -> 67.2) and over the tasks.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.eval import remote
from mint_jax.eval.report import plot_success, wilson

CLIENT = remote.CLIENTS / "metaworld_client.py"
STATE_DIM, ACTION_DIM = 39, 4
# The difficulty groups of Seo et al. 2022 ("Masked World Models for Visual Control", as used by TinyVLA and the
# MINT paper's Table 1), copied from LeRobot's `src/lerobot/envs/metaworld_config.json` (huggingface/lerobot,
# commit 1d6bc9dd, "DIFFICULTY_TO_TASKS"): 28 + 11 + 6 + 5 = the 50 tasks of MT50, each once.
GROUPS: dict[str, tuple[str, ...]] = {
    "easy": (
        "button-press-v3", "button-press-topdown-v3", "button-press-topdown-wall-v3", "button-press-wall-v3",
        "coffee-button-v3", "dial-turn-v3", "door-close-v3", "door-lock-v3", "door-open-v3", "door-unlock-v3",
        "drawer-close-v3", "drawer-open-v3", "faucet-close-v3", "faucet-open-v3", "handle-press-v3",
        "handle-press-side-v3", "handle-pull-v3", "handle-pull-side-v3", "lever-pull-v3", "plate-slide-v3",
        "plate-slide-back-v3", "plate-slide-back-side-v3", "plate-slide-side-v3", "reach-v3", "reach-wall-v3",
        "window-close-v3", "window-open-v3", "peg-unplug-side-v3",
    ),
    "medium": (
        "basketball-v3", "bin-picking-v3", "box-close-v3", "coffee-pull-v3", "coffee-push-v3", "hammer-v3",
        "peg-insert-side-v3", "push-wall-v3", "soccer-v3", "sweep-v3", "sweep-into-v3",
    ),
    "hard": ("assembly-v3", "hand-insert-v3", "pick-out-of-hole-v3", "pick-place-v3", "push-v3", "push-back-v3"),
    "very_hard": ("shelf-place-v3", "disassemble-v3", "stick-pull-v3", "stick-push-v3", "pick-place-wall-v3"),
}  # fmt: skip
GROUP_NAMES = {"easy": "Easy", "medium": "Medium", "hard": "Hard", "very_hard": "Very Hard"}
MT50 = tuple(sorted(t for tasks in GROUPS.values() for t in tasks))
# metaworld 3.1.1's MT10 (`metaworld.MT10().train_classes`, in its order)
MT10 = (
    "reach-v3", "push-v3", "pick-place-v3", "door-open-v3", "drawer-open-v3", "drawer-close-v3",
    "button-press-topdown-v3", "peg-insert-side-v3", "window-open-v3", "window-close-v3",
)  # fmt: skip
SUITES = {"mt50": MT50, "mt10": MT10}
# the paper's Table 1 (image-based, LeRobot's 50 demonstrations per task): group averages and their mean
PAPER = {"MINT-4B": (82.1, 72.4, 58.3, 56.0, 67.2), "pi0": (77.9, 51.8, 53.3, 20.0, 50.8)}


def group_of(task: str) -> str:
    for g, tasks in GROUPS.items():
        if task in tasks:
            return g
    raise ConfigError(f"unknown MetaWorld task '{task}'")


def resolve_tasks(names) -> list[str]:
    """'mt50' | 'mt10' | task names (any mix; order kept, duplicates dropped) -> task names; a one-line
    ConfigError naming an unknown one."""
    out: list[str] = []
    for n in names or ["mt50"]:
        got = SUITES.get(n.lower(), (n,))
        unknown = [t for t in got if t not in MT50]
        if unknown:
            raise ConfigError(
                f"unknown MetaWorld task '{n}' (use mt50, mt10 or a task name such as reach-v3, pick-place-v3)"
            )
        out += [t for t in got if t not in out]
    return out


# ------------------------------------------------------------------ demonstrations
class _Progress:
    """One stderr line: done / total episodes, successes, rate and ETA."""

    def __init__(self, what: str, total: int, enabled: bool = True):
        self.what, self.total, self.enabled, self.t0 = what, total, enabled, time.monotonic()
        self.done = self.ok = 0

    def __call__(self, event: dict) -> None:
        if event.get("type") != "episode":
            return
        self.done += 1
        self.ok += bool(event["success"])
        if not self.enabled:
            return
        dt = time.monotonic() - self.t0
        eta = dt / self.done * (self.total - self.done)
        sys.stderr.write(
            f"\r[{self.what}] {self.done}/{self.total} episodes, {self.ok} successful, "
            f"{self.done / max(dt, 1e-9):.2f} ep/s, ETA {eta / 60:.1f} min ({event['task']})   "
        )
        sys.stderr.flush()
        if self.done == self.total:
            sys.stderr.write("\n")


def collect_demos(
    tasks, episodes: int, *, out_npz, seed: int = 0, image_size: int = 0, progress: bool = True, timeout=None
) -> dict:
    """Run the client's scripted experts (`demos` mode) in `.venv-metaworld`: `out_npz/<task>.npz` per task.
    Returns {"seconds", "episodes", per task {"attempts", "successes"}}."""
    if episodes < 1:
        raise ConfigError(f"--episodes-per-task must be >= 1, got {episodes}")
    python = remote.env_python("metaworld")
    args = ["demos", "--tasks", *tasks, "--episodes", episodes, "--seed", seed, "--out", out_npz]
    args += ["--image-size", image_size] if image_size else []
    t0 = time.monotonic()
    events = remote.run_client(
        python, CLIENT, args, on_event=_Progress("demos", len(tasks) * episodes, progress), timeout=timeout
    )
    per_task = {t: {"attempts": 0, "successes": 0} for t in tasks}
    for e in events:
        if e["type"] == "episode":
            per_task[e["task"]]["attempts"] += 1
            per_task[e["task"]]["successes"] += bool(e["success"])
    return {"seconds": time.monotonic() - t0, "tasks": per_task}


def read_npz(tasks, npz_dir) -> tuple[list[dict], dict]:
    """The successful episodes of `npz_dir/<task>.npz` ({"task", "instruction", "state", "action"[, "image"]}),
    and per task {"attempts", "successes"}."""
    episodes, stats = [], {}
    for task in tasks:
        path = pathlib.Path(npz_dir) / f"{task}.npz"
        if not path.exists():
            raise ConfigError(f"{path}: no demonstrations of {task} (the client wrote none)")
        z = np.load(path)
        ends = np.cumsum(z["lengths"])
        starts = ends - z["lengths"]
        ok = z["success"]
        stats[task] = {"attempts": int(len(ok)), "successes": int(ok.sum())}
        for lo, hi, good in zip(starts, ends, ok):
            if not good:
                continue
            ep = {"task": task, "instruction": str(z["instruction"]), "state": z["state"][lo:hi]}
            ep["action"] = z["action"][lo:hi]
            if "image" in z:
                ep["image"] = z["image"][lo:hi]
            episodes.append(ep)
    return episodes, stats


def to_rlds_episode(ep: dict, index: int) -> dict:
    t = len(ep["action"])
    obs = {"state": ep["state"].astype(np.float32)}
    if "image" in ep:
        obs["image"] = ep["image"]
    last = np.arange(t) == t - 1
    return {
        "steps": {
            "observation": obs,
            "action": ep["action"].astype(np.float32),
            "language_instruction": [ep["instruction"]] * t,
            "reward": last.astype(np.float32),
            "discount": np.ones(t, np.float32),
            "is_first": np.arange(t) == 0,
            "is_last": last,
            "is_terminal": last,
        },
        "episode_metadata": {"file_path": f"metaworld/{ep['task']}/{index:06d}", "task": ep["task"]},
    }


def write_demos(episodes: list[dict], out, *, overwrite: bool = False, num_shards: int = 8) -> pathlib.Path:
    """Episodes as an RLDS dataset `out/1.0.0` (the data layer detects layout `metaworld` / `metaworld_rgb`)."""
    from mint_jax.data._tf import tfds  # TensorFlow only where RLDS is written (the evaluation needs none)
    from mint_jax.data.writer import episode_features, write_rlds

    if not episodes:
        raise ConfigError("no successful MetaWorld demonstrations to write")
    image = episodes[0].get("image")
    feats = episode_features(
        action_dim=ACTION_DIM,
        state_dim=STATE_DIM,
        cameras=("image",) if image is not None else (),
        image_shape=image.shape[1:] if image is not None else (1, 1, 3),
        metadata_extras={"task": tfds.features.Text()},
    )
    rlds = [to_rlds_episode(ep, i) for i, ep in enumerate(episodes)]
    return write_rlds(out, "metaworld", feats, {"train": rlds}, num_shards=num_shards, overwrite=overwrite)


# ------------------------------------------------------------------ evaluation
def check_policy(policy) -> None:
    """A checkpoint MetaWorld can run: 4-D actions, the 39-D state, no camera but 'primary'; one-line ConfigError."""
    a = policy.sdat_cfg.action_dim
    if a != ACTION_DIM:
        raise ConfigError(f"the checkpoint's actions have {a} dims; MetaWorld takes {ACTION_DIM} (xyz + gripper)")
    s = policy.normalizer.state_dim or policy.cfg.context.state_dim
    if s != STATE_DIM:
        raise ConfigError(f"the checkpoint's state has {s} dims; MetaWorld's observation has {STATE_DIM}")
    ctx = policy.cfg.context
    cams = tuple(ctx.cameras) if ctx.vision != "none" else ()
    if any(c != "primary" for c in cams):
        raise ConfigError(f"the checkpoint reads cameras {list(cams)}; the MetaWorld client renders 'primary' only")


def image_size(policy) -> int:
    ctx = policy.cfg.context
    return int(ctx.image_size[0]) if ctx.vision != "none" and ctx.cameras else 0


def evaluate(
    policy,
    tasks,
    *,
    episodes: int,
    replan_every: int,
    seed: int,
    out,
    ensemble: str = "intent",
    progress: bool = True,
    max_steps: int | None = None,
    timeout=None,
) -> dict:
    """Serve `policy` (a checked `Policy`), run the client's `eval` mode, write results.json, report.md and
    success.png under `out`; returns the results."""
    python = remote.env_python("metaworld")
    size = image_size(policy)
    t0 = time.monotonic()
    with remote.served(policy, layout="generic", replan_every=replan_every, ensemble=ensemble, seed=seed) as url:
        args = ["eval", "--server", url, "--tasks", *tasks, "--episodes", episodes, "--replan-every", replan_every]
        args += ["--seed", seed] + (["--image-size", size] if size else [])
        args += ["--max-steps", max_steps] if max_steps else []
        events = remote.run_client(
            python, CLIENT, args, on_event=_Progress("eval", len(tasks) * episodes, progress), timeout=timeout
        )
    seconds = time.monotonic() - t0
    eps = [{**e, "group": group_of(e["task"])} for e in events if e["type"] == "episode"]
    res = results(
        eps, events, seconds, replan_every=replan_every, seed=seed, episodes=episodes, max_steps=max_steps or 500
    )
    write_outputs(res, out)
    return res


def results(eps: list[dict], events: list[dict], seconds: float, **settings) -> dict:
    """`remote.summarize` by task and difficulty group, plus the paper's average over groups."""
    res = remote.summarize(eps, group_key="group")
    order = [g for g in GROUPS if g in res["groups"]]
    res["groups"] = {g: res["groups"][g] for g in order}
    res["average_over_groups"] = sum(res["groups"][g]["average_success"] for g in order) / len(order)
    res["average_over_tasks"] = res["average_success"]
    meta = next((e for e in events if e["type"] == "metadata"), {})
    res["settings"] = {
        **settings,
        "observation": "state (39,) + instruction" + (", images" if meta.get("cameras") else ""),
    }
    res["server"] = {k: v for k, v in meta.items() if k != "type"}
    res["timing"] = {"seconds": seconds, "episodes_per_second": len(eps) / seconds if seconds else None}
    return res


def _group_plot_input(res: dict) -> dict:
    rows = {}
    for g, row in res["groups"].items():
        n_tasks = len(row["tasks"])
        # the group's average over its tasks (as the paper); the interval is the pooled episodes' Wilson interval
        rows[f"{GROUP_NAMES[g]} ({n_tasks})"] = {**row, "success_rate": row["average_success"]}
    return {"tasks": rows, "average_success": res["average_over_groups"]}


def report_md(res: dict) -> str:
    s = res["settings"]
    lines = [
        "# MetaWorld evaluation",
        "",
        f"Observation: {s['observation']}; {s['episodes']} episodes per task, replan every {s['replan_every']}, "
        f"seed {s['seed']}; {res['episodes']} episodes in {res['timing']['seconds'] / 60:.1f} min.",
        "",
        "| group | tasks | success (task mean) | pooled episodes | 95% CI (pooled) |",
        "|---|---|---|---|---|",
    ]
    for g, row in res["groups"].items():
        lo, hi = row["ci95"]
        lines.append(
            f"| {GROUP_NAMES[g]} | {len(row['tasks'])} | {100 * row['average_success']:.1f}% | "
            f"{row['successes']}/{row['episodes']} | {100 * lo:.1f}-{100 * hi:.1f}% |"
        )
    lines += [
        f"| **Average over groups** | | **{100 * res['average_over_groups']:.1f}%** | | |",
        f"| Average over tasks | {len(res['tasks'])} | {100 * res['average_over_tasks']:.1f}% | | |",
        "",
        "Paper (Table 1, image-based): " + "; ".join(f"{k} avg {v[-1]}%" for k, v in PAPER.items()),
        "",
        "| task | group | success | 95% CI | mean length |",
        "|---|---|---|---|---|",
    ]
    for name, t in res["tasks"].items():
        lo, hi = t["ci95"]
        lines.append(
            f"| {name} | {GROUP_NAMES[group_of(name)]} | {t['successes']}/{t['episodes']} | "
            f"{100 * lo:.0f}-{100 * hi:.0f}% | {t['mean_length']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def write_outputs(res: dict, out) -> dict:
    """success.png (by group), report.md, then results.json (last: it marks a finished evaluation)."""
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"plot": plot_success(_group_plot_input(res), out / "success.png", title="MetaWorld by difficulty")}
    paths["report"] = out / "report.md"
    paths["report"].write_text(report_md(res))
    paths["results"] = out / "results.json"
    paths["results"].write_text(json.dumps(res, indent=2))
    return paths


def expert_rate(stats: dict) -> tuple[int, int, tuple[float, float]]:
    """(successes, attempts, Wilson interval) over every task of `stats`."""
    k = sum(v["successes"] for v in stats.values())
    n = sum(v["attempts"] for v in stats.values())
    return k, n, wilson(k, n)
