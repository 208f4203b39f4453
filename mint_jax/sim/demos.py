"""Scripted demonstrations in MJX, written as an RLDS dataset the data layer reads (`mint sim demos`).

    eps = collect(["lift", "place"], episodes_per_task=50, seed=0)      # jitted, vmapped expert rollouts
    write_demos(eps, "demos/mint_sim")                                  # RLDS (TFDS on-disk format)

One compiled program rolls out every task of the suite (`TabletopEnv` over a `TaskTable`): `lax.scan`
over segments of `segment` steps, `vmap` over episodes, in batches of `batch_envs`. An episode is
kept when its expert succeeds; it ends `settle` steps after the first success (failures are counted
and dropped). Each step stores the 16-D state, the expert's canonical action (the one executed, unless
`noise` perturbed it), its phase label (`tasks.PHASES`), and the qpos / target position for rendering.

Schema (LIBERO-style; `data/standardize.py` detects it as layout `mint_sim` / `mint_sim_rgb`):
    steps/observation/state (16,) float32, [steps/observation/image, wrist_image (S, S, 3) uint8 jpeg]
    steps/action (7,) float32, steps/phase int32, steps/language_instruction, reward, discount,
    is_first, is_last, is_terminal;  episode_metadata/{file_path, task}
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.sim import tasks
from mint_jax.sim.control import MAX_DPOS
from mint_jax.sim.env import TabletopEnv
from mint_jax.sim.render import render_frames


@dataclasses.dataclass
class Episode:
    task: str
    instruction: str
    state: np.ndarray  # (T, 16)
    action: np.ndarray  # (T, 7)
    phase: np.ndarray  # (T,) int32
    qpos: np.ndarray  # (T, nq) before each action (for rendering)
    target: np.ndarray  # (T, 3) target (mocap) position

    def __len__(self):
        return len(self.action)


def segment_fn(env: TabletopEnv, length: int, noise: float = 0.0):
    """Jitted `(states (B,), keys (B, 2)) -> (states, per-step records (B, length, ...))`: `length`
    expert steps.

    `noise` > 0 is DART-style data collection (Laskey et al., 2017): the executed displacement is the
    expert's plus N(0, noise^2) metres per axis, while the *recorded* action stays the expert's clean
    response to the state it saw. The demonstrations then visit states off the nominal path and label
    them with the expert's correction, which is what a cloned policy needs once its own errors push it
    off that path."""

    def one(s, key):
        def body(s, k):
            a, info, label = env.expert(s)
            d = s.pipeline_state
            rec = {
                "state": s.obs,
                "action": a,
                "phase": label,
                "qpos": d.qpos,
                "target": d.mocap_pos[env.ids.target_mocap],
            }
            executed = a.at[:3].add(noise * jax.random.normal(k, (3,))) if noise > 0 else a
            s = env.step(s.replace(info=info), executed)
            rec["success"] = s.metrics["success"] > 0
            return s, rec

        return jax.lax.scan(body, s, jax.random.split(key, length))

    return jax.jit(jax.vmap(one))


def _progress(done: int, total: int, t0: float, kept: int):
    rate = done / max(time.time() - t0, 1e-9)
    sys.stderr.write(f"\r[demos] {done}/{total} episodes ({kept} successful)  {rate:.1f} ep/s")
    sys.stderr.flush()


def collect(
    task_names,
    episodes_per_task: int,
    *,
    seed: int = 0,
    batch_envs: int = 64,
    settle: int = 2,
    segment: int = 20,
    noise: float = 0.0,
    progress: bool = True,
    impl: str = "auto",
) -> tuple[list[Episode], dict]:
    """Expert episodes for each task -> (successful episodes, {task: {'attempts', 'successes'}}).

    Batches hold one task each where possible (episodes in task order), and a batch stops as soon as
    all its episodes have ended (success + `settle` steps, or the horizon): short tasks cost little.
    `noise` (metres per step, std) perturbs the executed displacement, DART-style (`segment_fn`). `impl`: the
    physics backend (`sim/env.py`; 'auto': MuJoCo C on a CPU, MJX elsewhere)."""
    if episodes_per_task < 1:
        raise ConfigError(f"episodes_per_task must be >= 1, got {episodes_per_task}")
    if not 0.0 <= noise <= MAX_DPOS:
        raise ConfigError(f"noise must be in [0, {MAX_DPOS}] metres per step (control.MAX_DPOS), got {noise}")
    env = TabletopEnv(task_names, impl=impl)
    n_tasks = len(env.tasks)
    total = n_tasks * episodes_per_task
    task_ids = np.repeat(np.arange(n_tasks), episodes_per_task)
    keys = jax.random.split(jax.random.PRNGKey(seed), total)
    noise_keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1), total)
    batch = min(batch_envs, total)
    reset = jax.jit(jax.vmap(env.reset))
    seg = segment_fn(env, segment, noise)
    episodes, stats = [], {t.name: {"attempts": 0, "successes": 0} for t in env.tasks}
    t0 = time.time()
    for lo in range(0, total, batch):
        ids = task_ids[lo : lo + batch]
        pad = batch - len(ids)  # keep one compiled shape: pad the last batch, drop the padding after
        ks, nks, pids = keys[lo : lo + batch], noise_keys[lo : lo + batch], ids
        if pad:
            ks, nks = (jnp.concatenate([k, k[:1].repeat(pad, 0)]) for k in (ks, nks))
            pids = np.concatenate([ids, ids[:1].repeat(pad)])
        # committed like the segment's outputs, so the second segment call does not compile again
        s = jax.device_put(reset(ks, jnp.asarray(pids, jnp.int32)), jax.devices()[0])
        nks = jax.device_put(nks, jax.devices()[0])
        episodes += finish(env, seg, s, ids, nks, segment=segment, settle=settle, stats=stats)
        if progress:
            _progress(min(lo + batch, total), total, t0, len(episodes))
    if progress:
        sys.stderr.write("\n")
    return episodes, stats


def finish(
    env: TabletopEnv, seg, s, ids, keys, *, segment: int, settle: int, stats: dict, t_start=None
) -> list[Episode]:
    """The expert from states `s` (a batch of envs of tasks `ids`; the batch may be padded past `len(ids)`) to the end
    of each env's episode: its first success + `settle` steps, or its task's horizon counted from its episode step
    `t_start` ((len(ids),); None: 0, fresh resets). `seg` is `segment_fn(env, segment, ...)`, `keys` its noise keys.
    -> the successful episodes (from `s` on); `stats[task]` counts attempts and successes."""
    horizons = np.array([t.horizon for t in env.tasks])
    left = horizons[ids] - (0 if t_start is None else np.asarray(t_start))
    recs, t, limit = [], 0, int(left.max())
    first_ok = np.full(len(ids), -1)
    while t < limit:
        s, rec = seg(s, jax.vmap(jax.random.fold_in, (0, None))(keys, t))
        rec = jax.device_get(rec)
        recs.append(rec)
        ok = rec["success"][: len(ids)]
        hit = (first_ok < 0) & ok.any(1)
        first_ok[hit] = t + ok[hit].argmax(1)
        t += segment
        ends = np.where(first_ok >= 0, first_ok + 1 + settle, left)
        if (ends <= t).all():
            break
    rec = {k: np.concatenate([r[k] for r in recs], axis=1) for k in recs[0]}
    episodes = []
    for i, tid in enumerate(ids):
        task = env.tasks[tid]
        st = stats[task.name]
        st["attempts"] += 1
        if first_ok[i] < 0 or first_ok[i] >= left[i]:
            continue
        st["successes"] += 1
        end = min(int(first_ok[i]) + 1 + settle, int(left[i]))
        episodes.append(
            Episode(
                task.name,
                task.instruction,
                rec["state"][i, :end],
                rec["action"][i, :end],
                rec["phase"][i, :end].astype(np.int32),
                rec["qpos"][i, :end],
                rec["target"][i, :end],
            )
        )
    return episodes


def _images(ep: Episode, size: int):

    mocap = ep.target[:, None, :]
    return {
        "image": render_frames(ep.qpos, mocap_pos=mocap, camera="front", size=(size, size)),
        "wrist_image": render_frames(ep.qpos, mocap_pos=mocap, camera="wrist", size=(size, size)),
    }


def to_rlds_episode(ep: Episode, index: int, image_size: int = 0) -> dict:
    t = len(ep)
    obs = {"state": ep.state.astype(np.float32)}
    if image_size:
        obs.update(_images(ep, image_size))
    last = np.arange(t) == t - 1
    return {
        "steps": {
            "observation": obs,
            "action": ep.action.astype(np.float32),
            "phase": ep.phase.astype(np.int32),
            "language_instruction": [ep.instruction] * t,
            "reward": last.astype(np.float32),
            "discount": np.ones(t, np.float32),
            "is_first": np.arange(t) == 0,
            "is_last": last,
            "is_terminal": last,
        },
        "episode_metadata": {"file_path": f"mint_sim/{ep.task}/{index:06d}", "task": ep.task},
    }


def write_demos(
    episodes: list[Episode],
    out,
    *,
    image_size: int = 0,
    name: str = "mint_sim",
    num_shards: int = 4,
    overwrite: bool = False,
    progress: bool = True,
) -> pathlib.Path:
    """Write episodes as an RLDS dataset under `out` (folder `out/1.0.0`); returns that folder."""
    from mint_jax.data._tf import tfds  # TensorFlow only here: collecting and evaluating need none
    from mint_jax.data.writer import episode_features, write_rlds

    if not episodes:
        raise ConfigError("no successful demonstrations to write")
    F = tfds.features
    cams = ("image", "wrist_image") if image_size else ()
    feats = episode_features(
        state_dim=tasks.STATE_DIM,
        cameras=cams,
        image_shape=(image_size, image_size, 3),
        step_extras={"phase": F.Scalar(dtype=np.int32)},
        metadata_extras={"task": F.Text()},
    )
    rlds = []
    for i, ep in enumerate(episodes):
        rlds.append(to_rlds_episode(ep, i, image_size))
        if progress and image_size:
            sys.stderr.write(f"\r[demos] rendered {i + 1}/{len(episodes)} episodes")
    if progress and image_size:
        sys.stderr.write("\n")
    return write_rlds(out, name, feats, {"train": rlds}, num_shards=num_shards, overwrite=overwrite)


def read_demos(path, task_names) -> dict[str, dict[str, np.ndarray]]:
    """{task: {"action": (T, 7), "state": (T, 16)}} of the first episode of each task in a `mint sim demos` dataset
    (the demonstrations `mint eval mjx --inject` injects). Accepts the dataset folder or its `1.0.0`."""
    from mint_jax.data._tf import tfds
    from mint_jax.data.rlds import open_rlds

    src = open_rlds(path)  # resolves the version folder, names what is missing or malformed
    root = src.directory
    if "task" not in src.features["episode_metadata"]:
        raise ConfigError(f"{root}: episodes carry no episode_metadata/task (not written by `mint sim demos`)")
    want, found = set(task_names), {}
    for ep in tfds.as_numpy(src.builder.as_dataset(split=src.split)):
        task = ep["episode_metadata"]["task"].decode()
        if task in want and task not in found:
            steps = list(ep["steps"])
            found[task] = {
                "action": np.stack([s["action"] for s in steps]).astype(np.float32),
                "state": np.stack([s["observation"]["state"] for s in steps]).astype(np.float32),
            }
            if len(found) == len(want):
                break
    missing = sorted(want - set(found))
    if missing:
        raise ConfigError(f"{root}: no demonstration of task(s) {missing}")
    return found
