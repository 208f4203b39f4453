"""`mint quickstart`: the project's main job on an embedded default, end to end on a laptop CPU.

    demos (MJX scripted experts, `mint sim demos`)  ->  SDAT (`sdat_sim`)  ->  MINT policy
    (`mint30m_sim`)  ->  recovery demos (the policy drives, the expert finishes; `eval/recovery.py`)  ->  the policy
    refined on demos + recovery demos  ->  batched MJX evaluation (`mint eval mjx`)  ->  OUT/report.md

`--recovery-episodes 0 --refine-steps 0` leaves out the recovery round (behaviour cloning on the demos alone).

The demonstrations and the evaluation step the same physics: MuJoCo C from the jitted loops on a CPU (impl
'c', `sim/cphysics.py`), MJX's JAX backend on an accelerator (`sim/env.py: default_impl`).

Each stage writes under OUT (demos/, sdat/, policy/, recovery/, refine/, eval/) and records what it was made from in
OUT/stages/NAME.json (`quickstart/stages.py`): a stage is skipped when its record is complete and its inputs
(parameters, the upstream stages' ids) are unchanged; an interrupted trainer stage resumes from its last
checkpoint; a stage whose upstream changed is redone. SIGTERM or Ctrl-C stops the pipeline (exit 143 /
130) with nothing downstream run. `--overwrite` redoes every stage. `--dummy` is a seconds-scale smoke run
(tests/test_quickstart.py), not a meaningful policy.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import sys
import time

from mint_jax import compile_cache
from mint_jax.quickstart import stages as st
from mint_jax.quickstart.report import chain, final_policy, machine_description, write_report

# 120 demonstrations per task, the tokenizer 4,000 steps, the policy 3,000 steps, then the recovery round (60 episodes
# per task that the policy drives and the expert finishes, the policy refined 1,500 steps on both): 87.5% / 85.4% on
# evaluation seeds 1 / 2 on a 2-core Zen 5 EPYC, MuJoCo C physics, in 720 s there on a slow day (2026-12-25; the same
# settings on another day of that machine ran 442 s without the recovery round). Without it: 82.3% / 80.2%; with 1,500
# more steps on the demonstrations alone instead: 81.2% / 75.0%; refined 1,000 steps: 90.6% / 83.3% (docs/results.md).
# Without state donation on the CPU (its compiled programs differ, so another sample of the same pipeline): 83.3% /
# 82.3% in 492-691 s there (three fresh runs, identical policies; 2026-12-25, the eighth and ninth sessions). With the
# tokenizer trained on dense convs (the ninth session): 81.3% / 87.5% in 654 s (a slow period); over training seeds 0 /
# 1 / 2 (`mint ablate --study ensemble`) 81.3 / 67.7 / 91.7% on each one's evaluation seed: the seed moves it most
DEFAULTS = dict(
    episodes=120,
    demo_noise=0.0,
    tokenizer_steps=4000,
    policy_steps=3000,
    recovery_episodes=60,
    refine_steps=1500,
    num_envs=96,
    episodes_per_task=24,
)
DUMMY = dict(
    episodes=2,
    demo_noise=0.0,
    tokenizer_steps=20,
    policy_steps=20,
    recovery_episodes=1,
    refine_steps=10,
    num_envs=4,
    episodes_per_task=1,
)

# Seconds per stage on a CI-like machine, a 2-core AMD EPYC of family 26 model 2 (Zen 5, 2.6 GHz), as (fixed, per
# unit, unit): demos per episode (all tasks), the trainers per step, the evaluation per episode (all tasks), MuJoCo C's
# physics. Fitted to the quickstarts measured there on 2026-12-24 (docs/results.md): demos 17-22 s for 480 episodes
# and 26 s for 960; the tokenizer 125 s for 2,000 steps, 184 s for 4,000, 255 s for 6,000; the policy (no layer loop)
# 216 s and 272 s for 3,000 steps; the evaluation 17-28 s for 96 episodes; on 2026-12-25 (a slower day there: the
# policy 275-290 s for 3,000 steps) the recovery round 28-37 s for 240-320 episodes and its refinement 95-163 s for
# 1,000-1,500 steps; on 2026-12-25 again, without state donation and with the compilation cache (the refine stage loads
# the policy stage's programs), the policy 225-237 s for 3,000 steps and the refine 88-109 s for 1,500 (docs/results.md,
# the eighth session). Printed as the estimate before the stages run; after each stage the quickstart rescales the rest
# by this machine's measured pace (`pace_message`). A Zen 1 EPYC (family 23 model 1, 2.0 GHz) ran the same stages
# 2-3x slower on 2026-12-24 (1,147 s for the pipeline of then).
COST = {
    "demos": (14.0, 0.012, "episodes"),
    "tokenizer": (66.0, 0.031, "tokenizer_steps"),
    "policy": (30.0, 0.062, "policy_steps"),
    "recovery": (15.0, 0.08, "recovery_episodes"),
    "refine": (8.0, 0.058, "refine_steps"),
    "evaluation": (10.0, 0.12, "episodes_per_task"),
}
RECOVERY_SEED = 3  # the recovery round's envs: seed + 3 (the evaluation runs seed + 1; `mint eval mjx --seed 2` next)
COST_MACHINE = "a 2-core Zen 5 AMD EPYC at 2.6 GHz, 2026-12-24"


def _say(msg: str):
    print(f"[quickstart] {msg}", flush=True)


def estimate(p: dict, n_tasks: int) -> dict[str, float]:
    """Seconds each stage takes on the reference machine (`COST`) with parameters `p`."""
    out = {}
    for name, (fixed, per, key) in COST.items():
        units = p.get(key, 0) * (n_tasks if key in ("episodes", "episodes_per_task", "recovery_episodes") else 1)
        out[name] = fixed + per * units
    return out


def resolve_params(params: dict | None = None, dummy: bool = False) -> dict:
    """`DEFAULTS` (or `DUMMY`) with `params` where not None; an unknown name is an error."""
    p = dict(DUMMY if dummy else DEFAULTS)
    unknown = set(params or {}) - set(p)
    if unknown:
        raise ValueError(f"unknown quickstart parameters {sorted(unknown)} (known: {sorted(p)})")
    p.update({k: v for k, v in (params or {}).items() if v is not None})
    return p


def demos_inputs(tasks, p: dict, seed: int, physics) -> dict:
    """What the demonstrations stage is made from (its record's inputs)."""
    return {"tasks": list(tasks), **{k: p[k] for k in ("episodes", "demo_noise")}, "seed": seed, "physics": physics}


def configs(out, p: dict, *, dummy: bool, seed: int, tokenizer_set=(), policy_set=()):
    """The tokenizer's and the first policy's configs of a run in folder `out` (`p`: `resolve_params`)."""
    from mint_jax.configs.policy import get_preset as policy_preset
    from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
    from mint_jax.overrides import apply_strings

    out = pathlib.Path(out)
    tcfg = tokenizer_preset("sdat_sim_dummy" if dummy else "sdat_sim").with_datasets([str(out / "demos")])
    tcfg = tcfg.replace(steps=p["tokenizer_steps"], checkpoint_every=_every(p["tokenizer_steps"]), seed=seed)
    tcfg = apply_strings(tcfg, tokenizer_set)
    pcfg = policy_preset("mint30m_sim_dummy" if dummy else "mint30m_sim").with_datasets([str(out / "demos")])
    pcfg = pcfg.replace(
        steps=p["policy_steps"], checkpoint_every=_every(p["policy_steps"]), tokenizer=str(out / "sdat"), seed=seed
    )
    return tcfg, apply_strings(pcfg, policy_set)


def made_alike(src, out, *, tasks=None, params=None, dummy=False, seed=0, tokenizer_set=(), policy_set=()) -> bool:
    """Whether the finished run in folder `src` (its evaluation recorded) trained its tokenizer and first policy with
    the configs that `run(out, ...)` with these arguments would use, on the same demonstrations' settings: a variant
    whose `--set` texts only restate defaults (e.g. `sdat.horizon=8`) is then a copy of `src` (`stages.seed_run`), not
    another training. The recovery round and the evaluation are left to `run`'s own checks."""
    from mint_jax.sim import tasks as sim_tasks

    src = pathlib.Path(src)
    recs = {n: st.read_record(st.record_path(src / "stages", n)) or {} for n in ("demos", "tokenizer", "policy")}
    done = st.read_record(st.record_path(src / "stages", "evaluation")) or {}
    if not (done.get("complete") and all(r.get("complete") for r in recs.values())):
        return False
    p = resolve_params(params, dummy)
    tcfg, pcfg = configs(out, p, dummy=dummy, seed=seed, tokenizer_set=tokenizer_set, policy_set=policy_set)
    want = demos_inputs(tasks or sim_tasks.DEFAULT_SUITE, p, seed, physics=None)
    same_demos = all(recs["demos"]["inputs"].get(k) == v for k, v in want.items() if k != "physics")
    return (
        same_demos
        and recs["tokenizer"]["inputs"].get("config") == st.portable(tcfg.to_dict(), out)
        and recs["policy"]["inputs"].get("config") == st.portable(pcfg.to_dict(), out)
    )


def run(
    out="runs/quickstart",
    *,
    tasks=None,
    params: dict | None = None,
    dummy: bool = False,
    overwrite: bool = False,
    seed: int = 0,
    progress: bool = True,
    tokenizer_set: tuple[str, ...] = (),
    policy_set: tuple[str, ...] = (),
    evaluations: dict[str, dict] | None = None,
    physics: str = "auto",
) -> dict:
    """Run (or continue) the pipeline under `out`; `params` overrides `DEFAULTS` (or `DUMMY`) where not None.
    `tokenizer_set` / `policy_set`: `--set` texts on the two presets (the ablation studies' variants, which the
    stage records then carry); `evaluations`: more evaluations of the same policy after the default one, name ->
    `EvalConfig` fields (e.g. {"temporal": {"ensemble": "temporal"}}: stage `evaluation_temporal` in
    OUT/eval_temporal). `physics`: the demonstrations' and the evaluation's (`sim/env.py: IMPLS`; 'auto': MuJoCo C
    on a CPU, MJX-JAX on an accelerator), recorded with both stages. Returns {params, tasks, dummy, records,
    timings_s}; raises `stages.Interrupted` on SIGTERM (the interrupted stage's record stays incomplete)."""
    from mint_jax.sim import tasks as sim_tasks
    from mint_jax.sim.env import resolve_impl

    p = resolve_params(params, dummy)
    if (p["recovery_episodes"] > 0) != (p["refine_steps"] > 0):
        from mint_jax.errors import ConfigError

        raise ConfigError(
            f"recovery_episodes {p['recovery_episodes']} and refine_steps {p['refine_steps']}: the recovery round "
            "needs both > 0 (both 0: no recovery round)"
        )
    with_recovery = p["recovery_episodes"] > 0
    upstream = chain(with_recovery)
    final = final_policy(upstream)
    task_names = tuple(tasks or sim_tasks.DEFAULT_SUITE)
    for t in task_names:
        sim_tasks.get_task(t)  # an unknown task is an error before anything runs
    out = pathlib.Path(out)
    if overwrite and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    dirs = {
        "demos": out / "demos",
        "tokenizer": out / "sdat",
        "policy": out / "policy",
        "recovery": out / "recovery",
        "refine": out / "refine",
        "evaluation": out / "eval",
    }
    records_dir = out / "stages"
    info = {"params": p, "tasks": list(task_names), "dummy": dummy, "records": {}, "timings_s": {}}

    tcfg, pcfg = configs(out, p, dummy=dummy, seed=seed, tokenizer_set=tokenizer_set, policy_set=policy_set)

    def refine_cfg():
        """The policy's config on demos + recovery demos from the policy stage's checkpoint. Its statistics are computed
        over both datasets (the trainer's default): with the first policy's statistics instead, two runs (one with
        other settings too) reached 162 and 163 of 192 episodes against 166-168 (2026-12-25, docs/results.md)."""
        pol = info["records"].get("policy") or st.read_record(st.record_path(records_dir, "policy")) or {}
        init = f"{dirs['policy']}@{pol['outputs']['step']}" if pol.get("complete") else str(dirs["policy"])
        return pcfg.with_datasets([str(dirs["demos"]), str(dirs["recovery"])]).replace(
            steps=p["refine_steps"], checkpoint_every=_every(p["refine_steps"]), init_from=init
        )

    extra_evals = {f"evaluation_{k}": v for k, v in (evaluations or {}).items()}
    for name in extra_evals:
        dirs[name] = out / name.replace("evaluation", "eval", 1)
    # the physics of the demonstrations and of the evaluation: by default MuJoCo C on a CPU, MJX on an accelerator
    physics = resolve_impl(physics)
    eval_params = dict(
        tasks=list(task_names),
        num_envs=p["num_envs"],
        episodes_per_task=p["episodes_per_task"],
        seed=seed + 1,
        impl=physics,
    )

    def demos(resume: bool) -> dict:
        from mint_jax.sim import demos as d

        eps, stats = d.collect(
            task_names, p["episodes"], seed=seed, noise=p["demo_noise"], progress=progress, impl=physics
        )
        path = d.write_demos(eps, dirs["demos"], overwrite=True, progress=progress)
        (path / "expert_stats.json").write_text(json.dumps(stats, indent=2))
        return {"dataset": str(path.relative_to(out)), "files": st.digest_files(path), "expert": stats}

    def trainer(kind: str, make_cfg, workdir: pathlib.Path):
        def go(resume: bool) -> dict:
            cfg = make_cfg()
            if kind == "tokenizer":
                from mint_jax.train.tokenizer import train
            else:
                from mint_jax.train.policy import train
            from mint_jax.train.lifecycle import stop_when

            with stop_when(st.caught):  # a signal whose exception was dropped stops the trainer at its next step
                s = train(cfg, workdir, resume=resume, overwrite=not resume, progress=progress)
            if s.get("preempted"):
                raise st.Interrupted("SIGTERM", f"at step {s['step']}, checkpoint written")
            ckpt = workdir / "checkpoints" / str(s["step"])
            metrics = json.loads((workdir / "eval" / "metrics.json").read_text())
            return {
                "checkpoint": str(ckpt.relative_to(out)),
                "step": s["step"],
                "files": st.digest_files(ckpt),
                "eval": metrics,
            }

        return go

    def recovery(resume: bool) -> dict:
        from mint_jax.eval.recovery import collect_recovery
        from mint_jax.policy.api import Policy
        from mint_jax.sim import demos as d

        step = info["records"]["policy"]["outputs"]["step"]
        eps, stats = collect_recovery(
            Policy.load(dirs["policy"], step=step),
            task_names,
            p["recovery_episodes"],
            seed=seed + RECOVERY_SEED,
            impl=physics,
            progress=progress,
        )
        path = d.write_demos(eps, dirs["recovery"], overwrite=True, progress=progress)
        (path / "expert_stats.json").write_text(json.dumps(stats, indent=2))
        return {
            "dataset": str(path.relative_to(out)),
            "files": st.digest_files(path),
            "expert": stats,
            "policy_checkpoint_step": step,
        }

    def evaluate(name: str = "evaluation", fields: dict | None = None):
        def go(resume: bool) -> dict:
            from mint_jax.eval.mjx import EvalConfig, Evaluator
            from mint_jax.eval.report import write_all
            from mint_jax.policy.api import Policy

            ecfg = EvalConfig(**{**eval_params, **(fields or {}), "tasks": task_names})
            step = info["records"][final]["outputs"]["step"]
            ev = Evaluator(Policy.load(dirs[final], step=step), ecfg)
            res = ev.run(progress=progress)
            write_all(res, ev.env, dirs[name])
            per_task = {k: v["success_rate"] for k, v in res["tasks"].items()}
            return {
                "average_success": res["average_success"],
                "success": per_task,
                "policy_stage": final,
                "policy_checkpoint_step": step,
            }

        return go

    def ids(*names):  # the upstream stages' ids (from their records on disk before they have run here)
        recs = {n: info["records"].get(n) or st.read_record(st.record_path(records_dir, n)) or {} for n in names}
        return {n: r.get("id") if r.get("complete") else None for n, r in recs.items()}

    def present(*files):
        return lambda: all(f.exists() for f in files)

    plan = [
        ("demos", lambda: demos_inputs(task_names, p, seed, physics),
         demos, False, present(dirs["demos"] / "1.0.0" / "expert_stats.json")),
        ("tokenizer", lambda: {"config": tcfg.to_dict(), **ids(*upstream["tokenizer"])},
         trainer("tokenizer", lambda: tcfg, dirs["tokenizer"]), True,
         present(dirs["tokenizer"] / "eval" / "metrics.json")),
        ("policy", lambda: {"config": pcfg.to_dict(), **ids(*upstream["policy"])},
         trainer("policy", lambda: pcfg, dirs["policy"]), True, present(dirs["policy"] / "eval" / "metrics.json")),
    ] + ([
        ("recovery", lambda: {"episodes": p["recovery_episodes"], "seed": seed + RECOVERY_SEED, "physics": physics,
                              **ids(*upstream["recovery"])},
         recovery, False, present(dirs["recovery"] / "1.0.0" / "expert_stats.json")),
        ("refine", lambda: {"config": refine_cfg().to_dict(), **ids(*upstream["refine"])},
         trainer("policy", refine_cfg, dirs["refine"]), True, present(dirs["refine"] / "eval" / "metrics.json")),
    ] if with_recovery else []) + [
        ("evaluation", lambda: {**eval_params, **ids(*upstream["evaluation"])},
         evaluate(), False, present(dirs["evaluation"] / "results.json")),
    ] + [
        (name, lambda f=fields: {**eval_params, **f, **ids(*upstream["evaluation"])},
         evaluate(name, fields), False, present(dirs[name] / "results.json"))
        for name, fields in extra_evals.items()
    ]  # fmt: skip
    est = _announce(plan, dirs, records_dir, p, len(task_names))
    t_all = time.time()
    with compile_cache.use(out / "xla_cache"):  # e.g. the refine stage loads the policy stage's programs
        run_plan(plan, dirs, records_dir, info, estimates={n: est[n.split("_")[0]] for n, *_ in plan})
    info["timings_s"]["total"] = time.time() - t_all
    st.check(None, "after the last stage, before the report")
    report = write_report(out, info)
    _say(f"report: {report}")
    return info


def run_plan(plan, dirs, records_dir, info: dict, say=_say, estimates: dict[str, float] | None = None) -> None:
    """Run `plan`'s stages in order (`stages.run_stage`), each made from the records before it, into
    `info["records"]` / `info["timings_s"]`. The first interrupted one stops it: its `Interrupted` names it
    (also one raised between two stages: it names the next), and no later stage starts. With `estimates` (seconds
    per stage on the reference machine), each stage that ran is followed by the remaining stages' time at this
    machine's measured pace (`pace_message`)."""
    names = [name for name, *_ in plan]
    for i, (name, inputs, fn, resumable, outputs_present) in enumerate(plan):
        with st.named(name):
            stage = st.Stage(name, dirs[name], inputs(), fn, outputs_present, resumable)
            rec = st.run_stage(stage, records_dir, say=say)
            info["records"][name] = rec
            info["timings_s"][name] = None if rec.get("skipped") else rec["seconds"]
        if estimates and not rec.get("skipped") and i + 1 < len(plan):
            ran = {n: info["timings_s"][n] for n in names[: i + 1] if info["timings_s"].get(n) is not None}
            msg = pace_message(ran, estimates, names[i + 1 :])
            if msg:
                say(msg)


def pace_message(ran: dict[str, float], estimates: dict[str, float], remaining: list[str]) -> str:
    """'the remaining stages ≈ M min at this machine's pace (x R the reference)': R is the seconds the stages in
    `ran` took over their `estimates` (the reference machine's), M the remaining stages' estimates times R. The
    reference figures come from one machine (`COST_MACHINE`); a CPU 2-3x faster (2026-12-22's EPYC) or slower then
    sees its real pace after the first stage instead of the reference's total. '' when nothing to scale by."""
    est = sum(estimates[n] for n in ran)
    rest = sum(estimates[n] for n in remaining)
    if est <= 0 or not remaining:
        return ""
    pace = sum(ran.values()) / est
    return f"the remaining stages ≈ {rest * pace / 60:.1f} min at this machine's pace (x {pace:.1f} the reference)"


def _every(steps: int) -> int:
    """Checkpoint interval: about every 500 steps (a resume loses at most that much), and at the end."""
    return min(steps, 500)


def _announce(plan, dirs, records_dir, p, n_tasks) -> dict[str, float]:
    """Print the stages, what each will do (run / resume / skip) and how long it takes on the reference machine;
    -> the estimates (`estimate`)."""
    est = estimate(p, n_tasks)
    lines, total = [], 0.0
    upstream_changed = False
    for name, inputs, _fn, resumable, outputs_present in plan:
        how = st.status(st.Stage(name, dirs[name], inputs(), None, outputs_present, resumable), records_dir)
        if upstream_changed and how == "done":
            how = "run"
        upstream_changed |= how != "done"
        cost = est[name.split("_")[0]]  # evaluation_NAME: as the evaluation
        if how != "done":
            total += cost
        what = {"done": "done earlier, skipped", "resume": "resumes from its last checkpoint", "run": "runs"}[how]
        lines.append(f"  {name:<11} {what}" + (f" (≈ {cost / 60:.1f} min)" if how != "done" else ""))
    _say(f"this machine: {machine_description()}")
    _say(f"stages (estimates measured on {COST_MACHINE}; total ≈ {total / 60:.1f} min):")
    for line in lines:
        _say(line)
    return est


def cmd_quickstart(args) -> int:
    from mint_jax.errors import EXIT_INTERRUPTED

    try:
        with st.interruptions():
            info = run(
                args.out,
                tasks=args.task,
                params={k: getattr(args, k) for k in DEFAULTS},
                dummy=args.dummy,
                overwrite=args.overwrite,
                seed=args.seed,
                progress=not args.no_progress,
                physics=args.physics,
            )
    except st.Interrupted as e:
        where = f" in the {e.stage} stage" if e.stage else ""
        print(f"mint: quickstart stopped{where} ({e}); `mint quickstart` again resumes it", flush=True)
        return _stopped(e.exit_code, args)
    except KeyboardInterrupt as e:
        recs = [st.read_record(q) or {} for q in sorted((pathlib.Path(args.out) / "stages").glob("*.json"))]
        open_ = [r["stage"] for r in recs if r.get("complete") is False and "stage" in r]
        stage = getattr(e, "stage", None) or (open_[0] if open_ else None)
        where = f" in the {stage} stage" if stage else ""
        print(f"mint: quickstart interrupted{where} (Ctrl-C); `mint quickstart` again resumes it", flush=True)
        return _stopped(EXIT_INTERRUPTED, args)
    avg = info["records"]["evaluation"]["outputs"]["average_success"]
    print(
        f"mint: quickstart average success {100 * avg:.1f}% in "
        f"{info['timings_s']['total']:.0f} s -> {pathlib.Path(args.out) / 'report.md'}"
    )
    return 0


def _stopped(code: int, args) -> int:
    """The end of an interrupted quickstart: `code`, or, run as the `mint` command (`args.exit_at_once`), the
    process ends here with it (stdout / stderr flushed, then `os._exit`). A signal can cut short the wait for a
    jit compilation that goes on in an XLA thread; the interpreter's teardown then destroys the JAX client
    under it and the process dies of a segfault (exit 139, not 143 / 130). Nothing is lost: the records are
    written atomically, and a trainer's exception passed its checkpoint manager's `close` (which waits for
    its saves; a save is atomic too) before it got here."""
    if not getattr(args, "exit_at_once", False):
        return code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="demos -> SDAT -> MINT -> closed-loop evaluation -> report, on this machine")
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--task", action="append", help="task (repeat; default: the default suite)")
    for k, v in DEFAULTS.items():
        p.add_argument("--" + k.replace("_", "-"), type=type(v), default=None, help=f"default {v}")
    p.add_argument("--dummy", action="store_true", help="tiny smoke run (seconds of training)")
    p.add_argument("--overwrite", action="store_true", help="redo every stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--physics",
        default="auto",
        choices=("auto", "jax", "warp", "c"),
        help="the demos' and the evaluation's physics (auto: MuJoCo C on a CPU, MJX-JAX on an accelerator)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_quickstart, exit_at_once=True)  # `_stopped`
