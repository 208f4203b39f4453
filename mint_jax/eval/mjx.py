"""Batched closed-loop evaluation of a MINT policy in MJX (`mint eval mjx`).

    policy = Policy.load(ckpt)
    res = evaluate(policy, EvalConfig(tasks=("lift", "place"), num_envs=64, episodes_per_task=50))

Everything is one jitted, `vmap`ped function over N environments, in blocks of `replan_every` steps:

    plan:  state (N, 16) -> normalise -> policy (context + K scales, one `generate`) -> chunk (N, H, 7)
           -> each env's chunk enters its ensembler ring buffer, starting at the env's episode step
    then `replan_every` times:
           blended action at the episode step (intent ensemble by default) -> unnormalise -> MJX step
           -> success / horizon ends the episode: its result is recorded, the env and its buffer reset

so the policy runs once per `replan_every` control steps (the reference executes 4 steps of each
chunk). The physics is `cfg.impl`'s (`sim/env.py`): MuJoCo C through a host callback on a CPU by default (all
envs in one call), MJX-JAX on an accelerator, or MuJoCo Warp. All envs share the plan clock: an episode that
begins inside a block (after an auto-reset) holds still, gripper open, until the next plan (at most
`replan_every` - 1 of its steps; none at 1).
`lax.scan` runs `segment` steps (rounded up to whole blocks) per call (XLA:CPU deadlocks on very long
MJX scans of many envs, SIM-NOTES; segments also give progress). Environments are split evenly over the tasks (one
compiled program for all of them, `TaskTable`). Each env runs episodes back to back (auto-reset);
only its first K = ceil(tasks * episodes_per_task / N) episodes count, so the tally does not favour
short (successful) episodes. With `inject`, the s1 (intent) tokens of one expert demonstration per
task are forced, time-aligned with the episode step (one-shot intent injection). With `actor`
'expert' / 'expert_sdat' the scripted expert plans the chunks instead of the policy (oracles, `ACTORS`); with
'replay' each env plays the same demonstration's actions open loop (the one-shot baseline).

The loop is pure functions (`init`, `replan`, `step`, `block`, `segment`) of its state `EvalState`, a
NamedTuple of fixed-shape arrays, and of a `Loop` they close over (the env, the policy, the settings), as in
`policy/ensemble.py`; `Evaluator` jits them once and runs the env groups and segments on the host.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.eval.report import wilson
from mint_jax.policy import ensemble as ens
from mint_jax.policy.api import Policy
from mint_jax.policy.decode import SamplingConfig
from mint_jax.policy.injection import IntentInjector
from mint_jax.policy.observation import tokenize_prompts, trim_text_padding
from mint_jax.sim import tasks as sim_tasks
from mint_jax.sim.demos import collect
from mint_jax.sim.env import IMPLS, State, TabletopEnv, resolve_impl
from mint_jax.tokenizer.api import raw_to_actions
from mint_jax.tokenizer.model import SDAT

# Who plans each chunk. The oracles bound what the rest of the loop allows: 'expert' plans the scripted
# expert's next H actions (rolled out ahead in a copy of the env), 'expert_sdat' the same chunk after the
# policy's SDAT round trip (encode -> all scales -> decode). Both go through the same normalisation,
# ensembler and controller as the policy's chunks; their intent is the chunk's s1 codebook vector. 'replay' plays
# one demonstration per task (the injection's, `Evaluator(demos=...)`) open loop at the episode step, then holds
# still with the demonstration's last gripper command: no plan, no ensembler (the paper's one-shot "Replay" row).
ACTORS = ("policy", "expert", "expert_sdat", "replay")
ORACLES = ("expert", "expert_sdat")


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    tasks: tuple[str, ...] = sim_tasks.DEFAULT_SUITE
    num_envs: int = 64
    episodes_per_task: int = 50
    replan_every: int = 1  # the policy plans every env's next chunk every this many control steps
    ensemble: str = "intent"  # intent | temporal | action (CogACT) | none
    ensemble_set: tuple[str, ...] = ()  # 'KEY=VALUE' field changes (`ensemble.for_policy`): 'age_decay=0.1'
    sampling: SamplingConfig = SamplingConfig(method="greedy")
    inject: bool = False  # force the s1 tokens of one expert demo per task
    actor: str = "policy"  # policy | expert | expert_sdat | replay: who plans the chunks (`ACTORS`)
    segment: int = 20  # control steps per jitted call
    record_envs: int = 4  # envs whose first episode is kept for the GIF
    env_batch: int | None = None  # envs per compiled call: all on accelerators, 16 on CPU (below)
    seed: int = 0
    impl: str = "auto"  # physics: jax | warp | c | auto (c on a CPU, jax elsewhere; `sim/env.py`), resolved here
    # > 0: every episode of a task starts at the layout of its demonstration (the injected / replayed one, else one
    # rolled out here) with each object moved by up to +- this (m), as LIBERO's init states vary around one scene
    layout_jitter: float = 0.0
    track_expert: bool = False  # advance the scripted expert's phase with the real states while the policy drives
    # (the oracles always do): the expert can then take over mid-episode (`eval/recovery.py`)

    def __post_init__(self):
        if not self.tasks:
            raise ConfigError("EvalConfig.tasks is empty")
        for t in self.tasks:
            sim_tasks.get_task(t)
        if self.num_envs < 1 or self.episodes_per_task < 1 or self.replan_every < 1 or self.segment < 1:
            raise ConfigError(
                f"num_envs {self.num_envs}, episodes_per_task {self.episodes_per_task}, "
                f"replan_every {self.replan_every} and segment {self.segment} must be >= 1"
            )
        ens.for_policy(self.ensemble, "", self.ensemble_set)  # an unknown name or setting: ConfigError
        if self.actor not in ACTORS:
            raise ConfigError(f"actor must be one of {' | '.join(ACTORS)}, got {self.actor!r}")
        if self.impl not in (*IMPLS, "auto"):
            raise ConfigError(f"impl must be one of {' | '.join(IMPLS)} | auto, got {self.impl!r}")
        object.__setattr__(self, "impl", resolve_impl(self.impl))  # results.json names the physics that ran
        if self.num_envs < len(self.tasks):
            raise ConfigError(
                f"num_envs {self.num_envs} < the {len(self.tasks)} tasks {list(self.tasks)}: "
                "every task needs at least one env"
            )
        if self.layout_jitter < 0:
            raise ConfigError(f"layout_jitter must be >= 0 (metres), got {self.layout_jitter}")
        if self.inject and self.actor != "policy":
            raise ConfigError(f"inject needs actor='policy' (actor {self.actor!r} plans no tokens to force)")

    def batch(self) -> int:
        """Envs per compiled call. XLA:CPU deadlocked here on this loop with MJX's physics at N = 100 (and on
        plain MJX rollouts of 1,024 envs, SIM-NOTES), so MJX on a CPU runs groups of 16 one after another;
        MuJoCo C's physics (impl 'c') runs outside XLA and takes every env in one call."""
        if self.env_batch is not None:
            return min(self.env_batch, self.num_envs)
        if jax.default_backend() == "cpu" and self.impl != "c":
            return min(self.num_envs, 16)
        return self.num_envs

    @property
    def blocks_per_call(self) -> int:
        """Plan-then-`replan_every`-steps blocks per jitted call: `segment` rounded up to whole blocks."""
        return -(-self.segment // self.replan_every)

    @property
    def steps_per_call(self) -> int:
        return self.blocks_per_call * self.replan_every

    @property
    def total_envs(self) -> int:
        """num_envs rounded up to whole groups of `batch()`."""
        b = self.batch()
        return -(-self.num_envs // b) * b

    def task_of_env(self) -> np.ndarray:
        """(total_envs,) task index of each env: the tasks dealt out in turn (0, 1, ..., 0, 1, ...)."""
        return np.arange(self.total_envs) % len(self.tasks)

    @property
    def episodes_per_env(self) -> int:
        """Counted episodes per env: enough for `episodes_per_task` on the task with the fewest envs (when
        the tasks do not divide total_envs, the last tasks get one env fewer than the first)."""
        return math.ceil(self.episodes_per_task / (self.total_envs // len(self.tasks)))


def _check_policy(policy):
    ctx = policy.cfg.context
    if ctx.vision != "none":
        raise ConfigError(
            f"policy context vision='{ctx.vision}': `mint eval mjx` feeds the 16-D sim state and "
            "no camera images (no in-loop MJX renderer is fast enough yet, see "
            "benchmarks/mjx_render.py); train the policy with vision='none'"
        )
    if ctx.state_dim < sim_tasks.STATE_DIM:
        raise ConfigError(f"policy state_dim {ctx.state_dim} < the sim state's {sim_tasks.STATE_DIM}")
    d = policy.normalizer.state_dim
    if d is not None and d != sim_tasks.STATE_DIM:
        raise ConfigError(
            f"the policy's norm stats have a {d}-D state, the sim's is "
            f"{sim_tasks.STATE_DIM}-D: was it trained on `mint sim demos` data?"
        )


# ------------------------------------------------------------------------------ the jitted loop
# Pure functions of (Loop, EvalState), as in `policy/ensemble.py`. Letters: N envs per compiled call,
# K counted episodes per env, G recorded (GIF) envs, T the longest task horizon, H chunk horizon,
# C intent dims, Q qpos size, n the number of s1 tokens.

# the raw action of an env no chunk covers yet (an episode that began after the last plan): stay put,
# gripper open
HOLD_7 = np.array([0, 0, 0, 0, 0, 0, 1], np.float32)


class EvalState(NamedTuple):
    """The loop state of one group of N envs: the `lax.scan` carry, and what one jitted call donates and
    returns. Every leaf but `rng` has a leading env axis (N, or G for the recorded envs)."""

    env: State  # the envs' `TabletopEnv` state (info: task, episode step t, success)
    ensembles: ens.EnsembleState  # each env's ensembler ring buffer
    rng: jax.Array  # the loop's key, split at every control step
    episodes_N: jax.Array  # (N,) int32 episodes finished
    success_NK: jax.Array  # (N, K) bool the first K episodes' outcomes
    length_NK: jax.Array  # (N, K) int32 their lengths in control steps
    qpos_GTQ: jax.Array  # (G, T, Q) float32 the recorded envs' first-episode qpos per step
    target_G3: jax.Array  # (G, 3) their target positions
    tokens_GTn: jax.Array  # (G, T, n) int32 the s1 tokens planned at each step (-1: none)


@dataclasses.dataclass(frozen=True)
class Loop:
    """What the loop functions close over: settings fixed at compile time and constant arrays."""

    env: TabletopEnv
    policy: Policy  # its `generate`, `normalizer` and `sdat` (the params are an argument)
    cfg: EvalConfig
    ens_cfg: ens.EnsembleConfig
    envs: int  # N
    horizon: int  # H
    capacity: int  # ensembler slots
    intent_dim: int  # C
    episodes: int  # K
    recorded: int  # G
    state_pad: int  # zeros appended to the sim state up to the policy's state_dim
    text: tuple | None  # (ids, mask) (tasks, L) of each task's prompt; None: no text
    inject: jax.Array | None  # (tasks, T_demo, n) forced s1 tokens per demo step; None: no injection
    replay: jax.Array | None = None  # (tasks, T_demo, 7) raw demonstration actions (actor 'replay'); else None

    @property
    def oracle(self) -> bool:
        return self.cfg.actor in ORACLES


def make_loop(policy: Policy, cfg: EvalConfig, env: TabletopEnv, inject=None, replay=None) -> Loop:
    pcfg, h, nb = policy.cfg, policy.sdat_cfg.horizon, cfg.batch()
    text = None
    if pcfg.context.text != "none":
        ids, mask = trim_text_padding(*tokenize_prompts(pcfg.context, [t.instruction for t in env.tasks]))
        text = (jnp.asarray(ids), jnp.asarray(mask))
    hidden = pcfg.intent == "hidden" and cfg.actor == "policy"
    return Loop(
        env=env,
        policy=policy,
        cfg=cfg,
        ens_cfg=ens.for_policy(cfg.ensemble, pcfg.backbone, cfg.ensemble_set),
        envs=nb,
        horizon=h,
        capacity=-(-h // cfg.replan_every) + 1,
        intent_dim=pcfg.width if hidden else pcfg.code_dim,
        episodes=cfg.episodes_per_env,
        recorded=min(cfg.record_envs, nb),
        state_pad=pcfg.context.state_dim - sim_tasks.STATE_DIM,
        text=text,
        inject=inject,
        replay=replay,
    )


def policy_obs(loop: Loop, s_NS, tid_N) -> dict:
    """The policy's input for sim states (N, 16): normalised, zero-padded to its state_dim, the prompts."""
    s = loop.policy.normalizer.normalize_state(s_NS, xp=jnp)
    if loop.state_pad:
        s = jnp.concatenate([s, jnp.zeros((s.shape[0], loop.state_pad), s.dtype)], axis=1)
    obs = {"state": s.astype(jnp.float32)}
    if loop.text is not None:
        obs["text_ids"], obs["text_mask"] = loop.text[0][tid_N], loop.text[1][tid_N]
    return obs


def expert_chunk(env: TabletopEnv, h: int, s1):
    """The expert's next `h` actions from one env's state, rolled out in a copy of it (raw units)."""

    def body(c, _):
        a, info, _ = env.expert(c)
        return env.step(c.replace(info=info), a), a

    a0, info0, _ = env.expert(s1)
    rest = jax.lax.scan(body, env.step(s1.replace(info=info0), a0), None, length=h - 1)[1]
    return jnp.concatenate([a0[None], rest])


def plan_oracle(loop: Loop, params, s):
    """The expert's chunk (`expert_sdat`: after the SDAT round trip), normalised; intent: the mean s1
    codebook vector. -> (chunk (N, H, 7), intent (N, C), confidence (N,), s1 tokens (N, n))."""
    sdat, tp = loop.policy.sdat, {"params": params["tokenizer"]}
    raw = jax.vmap(lambda s1: expert_chunk(loop.env, loop.horizon, s1))(s)
    x = loop.policy.normalizer.normalize_actions(raw, xp=jnp)
    idx = sdat.apply(tp, x, method=SDAT.encode)
    if loop.cfg.actor == "expert_sdat":
        x = raw_to_actions(sdat.cfg, sdat.apply(tp, idx, method=SDAT.decode_indices))
    intent = sdat.apply(tp, idx[0], method=SDAT.codebook_vectors).mean(axis=1)
    return x, intent, jnp.ones(x.shape[:1], jnp.float32), idx[0]


def plan(loop: Loop, params, s, tid_N, key, forced):
    """-> (chunk (N, H, 7) normalised, intent (N, C), confidence (N,), s1 tokens (N, n))."""
    if loop.oracle:
        return plan_oracle(loop, params, s)
    out = loop.policy.generate(params, policy_obs(loop, s.obs, tid_N), key, sampling=loop.cfg.sampling, forced=forced)
    return out["actions"], out["intent"], out["confidence"], out["idx"][0]


def empty_ensembles(loop: Loop, n: int) -> ens.EnsembleState:
    one = ens.init(loop.capacity, loop.horizon, 7, loop.intent_dim)
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), one)


def record(buf_GTX, val_NX, t_ep, ep):
    """buf[i, t_ep[i]] = val[i] for the G recorded envs while in their first episode (within the buffer)."""
    g = buf_GTX.shape[0]
    rec = (ep[:g] == 0) & (t_ep[:g] < buf_GTX.shape[1])
    t_rec = jnp.minimum(t_ep[:g], buf_GTX.shape[1] - 1)
    rows = jnp.arange(g)
    return buf_GTX.at[rows, t_rec].set(jnp.where(rec[:, None], val_NX[:g], buf_GTX[rows, t_rec]))


def init(loop: Loop, rng, tid_N) -> EvalState:
    """Fresh episodes of the N envs of tasks `tid_N`, empty ensemblers and records."""
    k_env, k_loop = jax.random.split(rng)
    env, n, g, k = loop.env, loop.envs, loop.recorded, loop.episodes
    s = jax.vmap(env.reset)(jax.random.split(k_env, n), tid_N)
    return EvalState(
        env=s,
        ensembles=empty_ensembles(loop, n),
        rng=k_loop,
        episodes_N=jnp.zeros((n,), jnp.int32),
        success_NK=jnp.zeros((n, k), bool),
        length_NK=jnp.zeros((n, k), jnp.int32),
        qpos_GTQ=jnp.zeros((g, env.max_horizon, env.mj_model.nq), jnp.float32),
        target_G3=s.pipeline_state.mocap_pos[:g, env.ids.target_mocap],
        tokens_GTn=jnp.full((g, env.max_horizon, loop.policy.cfg.scales[0]), -1, jnp.int32),
    )


def replan(loop: Loop, params, st: EvalState) -> EvalState:
    """Every env gets a new chunk, starting at its episode step (one `generate` for the group)."""
    k_pol = jax.random.split(st.rng, 3)[1]  # `step` advances rng (this split keeps replan_every=1 runs
    tid, t_ep = st.env.info["task"], st.env.info["t"]  # identical to the loop that planned inside the step)
    forced = None
    if loop.inject is not None:
        forced = [loop.inject[tid, jnp.minimum(t_ep, loop.inject.shape[1] - 1)]]
    chunk, intent, conf, idx1 = plan(loop, params, st.env, tid, k_pol, forced)
    ensembles = jax.vmap(ens.add)(st.ensembles, chunk, intent, conf, t_ep)
    # the recorded envs: the s1 (intent) tokens planned (the forced ones under `inject`), at their step
    return st._replace(ensembles=ensembles, tokens_GTn=record(st.tokens_GTn, idx1, t_ep, st.episodes_N))


def blended_action(loop: Loop, ensembles: ens.EnsembleState, t_N):
    """(N, 7) raw actions at each env's episode step: its ensembler's blend, or HOLD_7 where no chunk covers it."""
    act_N7, w_NC = jax.vmap(lambda e, t: ens.action_at(e, t, loop.ens_cfg))(ensembles, t_N)
    return jnp.where((w_NC.sum(-1) > 0)[:, None], loop.policy.normalizer.unnormalize_actions(act_N7, xp=jnp), HOLD_7)


def replayed_action(loop: Loop, tid_N, t_N):
    """(N, 7) the task's demonstration action at each env's episode step; past its end: still, its last gripper."""
    demo = loop.replay[tid_N, jnp.minimum(t_N, loop.replay.shape[1] - 1)]
    hold = jnp.concatenate([jnp.zeros_like(demo[:, :6]), demo[:, 6:]], axis=1)
    return jnp.where((t_N < loop.replay.shape[1])[:, None], demo, hold)


def tally(loop: Loop, st: EvalState, done_N) -> EvalState:
    """Record the episodes that ended at this step (only the first K of each env count)."""
    s, ep, k = st.env, st.episodes_N, loop.episodes
    slot = jnp.minimum(ep, k - 1)
    write = done_N & (ep < k)
    n_idx = jnp.arange(ep.shape[0])
    success = st.success_NK.at[n_idx, slot].set(jnp.where(write, s.info["success"], st.success_NK[n_idx, slot]))
    length = st.length_NK.at[n_idx, slot].set(jnp.where(write, s.info["t"], st.length_NK[n_idx, slot]))
    return st._replace(success_NK=success, length_NK=length, episodes_N=ep + done_N.astype(jnp.int32))


def auto_reset(loop: Loop, st: EvalState, done_N, tid_N, key) -> EvalState:
    """Finished envs start their next episode (same task) with an empty buffer; the reset (an mjx.forward
    for every env) runs only on steps where some episode ended."""
    env, n = loop.env, done_N.shape[0]
    s = jax.lax.cond(
        done_N.any(),
        lambda s: env.where(done_N, jax.vmap(env.reset)(jax.random.split(key, n), tid_N), s),
        lambda s: s,
        st.env,
    )
    return st._replace(env=s, ensembles=env.where(done_N, empty_ensembles(loop, n), st.ensembles))


def step(loop: Loop, st: EvalState, _=None):
    """One control step of every env from its ensembler (no policy call)."""
    rng, _, k_reset = jax.random.split(st.rng, 3)
    s, tid, t_ep = st.env, st.env.info["task"], st.env.info["t"]
    if loop.oracle or loop.cfg.track_expert:  # the expert's phase advances with the real states, as in a demo
        s = s.replace(info=jax.vmap(lambda x: loop.env.expert(x)[1])(s))
    act_N7 = replayed_action(loop, tid, t_ep) if loop.replay is not None else blended_action(loop, st.ensembles, t_ep)
    # the recorded envs: their first episode's qpos per step
    qpos = record(st.qpos_GTQ, s.pipeline_state.qpos, t_ep, st.episodes_N)
    s = jax.vmap(loop.env.step)(s, act_N7)
    done = s.done > 0
    st = tally(loop, st._replace(env=s, rng=rng, qpos_GTQ=qpos), done)
    return auto_reset(loop, st, done, tid, k_reset), None


def block(loop: Loop, params, st: EvalState, _=None):
    """A plan for every env, then `replan_every` control steps: the policy runs once per block, so its
    cost is shared by `replan_every` steps (the reference executes 4 of each 16-step chunk). 'replay' plans nothing."""
    st = st if loop.replay is not None else replan(loop, params, st)
    return jax.lax.scan(functools.partial(step, loop), st, None, length=loop.cfg.replan_every)[0], None


def segment(loop: Loop, params, st: EvalState) -> EvalState:
    """`cfg.steps_per_call` control steps: `blocks_per_call` blocks."""
    return jax.lax.scan(functools.partial(block, loop, params), st, None, length=loop.cfg.blocks_per_call)[0]


def _make_env(cfg: EvalConfig, env: TabletopEnv | None, layouts=None) -> TabletopEnv:
    if env is None:
        kw = dict(layouts=layouts, layout_jitter=cfg.layout_jitter) if cfg.layout_jitter > 0 else {}
        return TabletopEnv(cfg.tasks, impl=cfg.impl, max_envs=max(cfg.batch(), 1), **kw)
    if cfg.layout_jitter > 0:
        raise ConfigError("Evaluator: layout_jitter > 0 builds its own env (around the demonstrations); pass no env")
    if [t.name for t in env.tasks] != [sim_tasks.get_task(t).name for t in cfg.tasks]:
        raise ConfigError(f"Evaluator: env tasks {[t.name for t in env.tasks]} != EvalConfig.tasks {list(cfg.tasks)}")
    return env


def demo_seed(seed: int) -> int:
    """The seed of the demonstrations an evaluation of seed `seed` injects or replays when none are given."""
    return seed + 10_007


def _layouts(demos: dict, tasks) -> np.ndarray:
    """(tasks, 3, 2) the xy of cube_a, cube_b and the target at each task's demonstration's first state."""
    no_state = [t for t in tasks if demos[t].get("state") is None]
    if no_state:
        raise ConfigError(f"layout_jitter: the demonstrations of {no_state} carry no states (actions only)")
    s0 = np.stack([demos[t]["state"][0] for t in tasks])
    return np.stack([s0[:, 4:6], s0[:, 7:9], s0[:, 10:12]], axis=1)


def _padded(per_task: list[np.ndarray]) -> np.ndarray:
    """(tasks, T_max, ...) each task's (T, ...) array, its last row repeated up to the longest."""
    t_max = max(len(x) for x in per_task)
    return np.stack([np.concatenate([x, np.repeat(x[-1:], t_max - len(x), 0)]) for x in per_task])


class Evaluator:
    """Builds the jitted segment function once for (policy, env suite, config). `env`: a prebuilt
    `TabletopEnv` of `cfg.tasks` (e.g. with other MJX collision caps); default `TabletopEnv(cfg.tasks)`."""

    def __init__(self, policy: Policy, cfg: EvalConfig, *, demos=None, env: TabletopEnv | None = None):
        """`demos`: one demonstration per task, {task: (T, 7) raw actions} or {task: {"action", "state"}} (the state
        (T, 16) gives `layout_jitter` its layout); None: rolled out here where injection, replay or layouts need one."""
        _check_policy(policy)
        self.policy, self.cfg = policy, cfg
        if cfg.inject or cfg.actor == "replay" or cfg.layout_jitter > 0:
            demos = self._demos(demos)
        self.env = _make_env(cfg, env, _layouts(demos, cfg.tasks) if cfg.layout_jitter > 0 else None)
        self.nb = cfg.batch()
        self.task_of_env = cfg.task_of_env()
        self.episodes_per_env = cfg.episodes_per_env
        inject = replay = None
        if cfg.inject:
            inject = jnp.asarray(self._demo_intents(demos))  # (tasks, T_demo, n_1)
        elif cfg.actor == "replay":
            replay = jnp.asarray(_padded([demos[t]["action"] for t in cfg.tasks]))  # (tasks, T, 7)
        self.loop = make_loop(policy, cfg, self.env, inject, replay)
        self.ens_cfg, self.horizon = self.loop.ens_cfg, self.loop.horizon
        self._init = jax.jit(functools.partial(init, self.loop))
        self._segment = jax.jit(functools.partial(segment, self.loop), donate_argnums=1)

    def init_carry(self, group: int = 0) -> EvalState:
        """The loop state of env group `group` (envs group*nb ... (group+1)*nb - 1), on the device."""
        nb = self.nb
        tid = jnp.asarray(self.task_of_env[group * nb : (group + 1) * nb], jnp.int32)
        key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.seed), group)
        # committed like the segment's outputs: else the second call compiles the program again
        return jax.device_put(self._init(key, tid), jax.devices()[0])

    def segment(self, carry: EvalState) -> EvalState:
        """`cfg.steps_per_call` control steps of every env in the group (the carry is donated)."""
        return self._segment(self.policy.params, carry)

    def _demos(self, demos) -> dict:
        """{task: {"action": (T, 7), "state": (T, 16) or None}}: `demos`, else one expert demonstration per task
        rolled out here with a seed the evaluation never uses (`demo_seed`)."""
        if demos is None:
            eps, _ = collect(self.cfg.tasks, 1, seed=demo_seed(self.cfg.seed), progress=False, impl=self.cfg.impl)
            demos = {}
            for e in eps:
                demos.setdefault(e.task, {"action": e.action, "state": e.state})
        missing = [t for t in self.cfg.tasks if t not in demos]
        if missing:
            what = "intent injection" if self.cfg.inject else "layout_jitter" if self.cfg.actor == "policy" else None
            raise ConfigError(f"{what or f'actor {self.cfg.actor!r}'}: no demonstration for task(s) {missing}")
        as_dict = lambda d: d if isinstance(d, dict) else {"action": d, "state": None}  # noqa: E731
        return {t: {k: None if v is None else np.asarray(v, np.float32) for k, v in as_dict(demos[t]).items()}
                for t in self.cfg.tasks}  # fmt: skip

    def _demo_intents(self, demos: dict):
        """(tasks, T, n_1) s1 tokens per demo step of each task's demonstration."""
        return _padded([IntentInjector.from_demo(self.policy, demos[t]["action"]).tokens[0] for t in self.cfg.tasks])

    def run(self, progress: bool = True) -> dict:
        cfg, nb, k = self.cfg, self.nb, self.episodes_per_env
        n_groups = cfg.total_envs // nb
        per_call = cfg.steps_per_call
        n_seg = math.ceil(k * self.env.max_horizon / per_call)
        t0 = time.time()
        compile_s, run_s, steps, outs = None, 0.0, 0, []
        for grp in range(n_groups):
            carry = self.init_carry(grp)
            for i in range(n_seg):
                t_seg = time.time()
                carry = self.segment(carry)
                ep = np.asarray(carry.episodes_N)
                if compile_s is None:
                    compile_s = time.time() - t0  # the first call: compile + one segment
                else:
                    run_s += time.time() - t_seg
                    steps += per_call
                if progress:
                    sys.stderr.write(
                        f"\r[eval] envs {grp * nb + 1}-{(grp + 1) * nb}/{cfg.total_envs}: step "
                        f"{(i + 1) * per_call}/{n_seg * per_call}, "
                        f"{int(np.minimum(ep, k).sum())}/{nb * k} episodes done"
                    )
                    sys.stderr.flush()
                if (ep >= k).all():
                    break
            outs.append(jax.device_get(carry))
        if progress:
            sys.stderr.write("\n")
        ep, succ, lens = (
            np.concatenate([getattr(o, f) for o in outs]) for f in ("episodes_N", "success_NK", "length_NK")
        )
        first = outs[0]
        return self._summarize(
            ep, succ, lens, first.qpos_GTQ, first.target_G3, first.tokens_GTn, steps, compile_s, run_s
        )

    def _summarize(self, ep, succ, lens, frames, target, tok1, steps, compile_s, run_s):

        cfg, k = self.cfg, self.episodes_per_env
        per_task = {}
        counted = np.arange(k)[None, :] < np.minimum(ep, k)[:, None]  # (N, K) finished episodes
        for i, task in enumerate(self.env.tasks):
            m = counted & (self.task_of_env == i)[:, None]
            s = succ[m]
            lo, hi = wilson(int(s.sum()), int(len(s)))
            per_task[task.name] = {
                "instruction": task.instruction,
                "episodes": int(len(s)),
                "successes": int(s.sum()),
                "success_rate": float(s.mean()) if len(s) else float("nan"),
                "ci95": [lo, hi],
                "mean_length": float(lens[m].mean()) if len(s) else float("nan"),
                "mean_length_success": float(lens[m][s].mean()) if s.any() else None,
                "horizon": task.horizon,
            }
        rates = [v["success_rate"] for v in per_task.values()]
        env_steps = steps * self.nb
        return {
            "tasks": per_task,
            "average_success": float(np.mean(rates)),
            "config": {**dataclasses.asdict(cfg), "sampling": dataclasses.asdict(cfg.sampling)},
            "timing": {
                "compile_and_first_segment_s": compile_s,
                "run_s": run_s,
                "timed_control_steps": steps,
                "envs": int(cfg.total_envs),
                "envs_per_call": int(self.nb),
                "env_steps_per_s": env_steps / run_s if run_s else None,
            },
            # the GIF envs' first episodes: task, length, the s1 tokens planned at each step
            "recorded": [
                {
                    "env": i,
                    "task": self.env.tasks[self.task_of_env[i]].name,
                    "length": int(lens[i, 0]),
                    "intent_tokens": tok1[i, : max(int(lens[i, 0]), 0)].tolist(),
                }
                for i in range(len(frames))
            ],
            "_frames": frames,
            "_target": target,
            "_frame_lengths": lens[: len(frames), 0],
        }


def evaluate(policy, cfg: EvalConfig, *, demos=None, progress: bool = True) -> dict:
    return Evaluator(policy, cfg, demos=demos).run(progress)
