"""`mint quickstart`: the project's main job on an embedded default, end to end on a laptop CPU.

    demos (MJX scripted experts, `mint sim demos`)  ->  SDAT (`sdat_sim`)  ->  MINT policy
    (`mint30m_sim`)  ->  batched MJX evaluation (`mint eval mjx`)  ->  OUT/report.md

Each stage writes under OUT (demos/, sdat/, policy/, eval/) and is skipped when its output already
exists (delete a folder, or pass --overwrite, to redo it). The report has the success table with 95%
intervals, the stage timings, the tokenizer's per-scale reconstructions and spectral energy per
scale, the policy's decoded actions, the success bars and a rollout GIF. `--dummy` is a seconds-scale
smoke run (tests/test_quickstart.py), not a meaningful policy.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import time

DEFAULTS = dict(episodes=80, demo_noise=0.0, tokenizer_steps=2000, policy_steps=3000, num_envs=96, episodes_per_task=24)
DUMMY = dict(episodes=2, demo_noise=0.0, tokenizer_steps=20, policy_steps=20, num_envs=4, episodes_per_task=1)


def _say(msg: str):
    print(f"[quickstart] {msg}", flush=True)


def _stage(name: str, out: pathlib.Path, done_marker: pathlib.Path, fn, timings: dict):
    if done_marker.exists():
        _say(
            f"{name}: found {done_marker.relative_to(out.parent) if out.parent in done_marker.parents else done_marker}"
            ", skipped"
        )
        timings[name] = None
        return
    _say(f"{name} ...")
    t0 = time.time()
    fn()
    timings[name] = time.time() - t0
    _say(f"{name}: {timings[name]:.0f} s")


def run(
    out="runs/quickstart",
    *,
    tasks=None,
    episodes=None,
    demo_noise=None,
    tokenizer_steps=None,
    policy_steps=None,
    num_envs=None,
    episodes_per_task=None,
    dummy: bool = False,
    overwrite: bool = False,
    seed: int = 0,
    progress: bool = True,
) -> dict:
    from mint_jax.configs.policy import get_preset as policy_preset
    from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
    from mint_jax.sim import tasks as sim_tasks

    p = dict(DUMMY if dummy else DEFAULTS)
    for k, v in dict(
        episodes=episodes,
        demo_noise=demo_noise,
        tokenizer_steps=tokenizer_steps,
        policy_steps=policy_steps,
        num_envs=num_envs,
        episodes_per_task=episodes_per_task,
    ).items():
        if v is not None:
            p[k] = v
    task_names = tuple(tasks or sim_tasks.DEFAULT_SUITE)
    out = pathlib.Path(out)
    if overwrite and out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    demos_dir, sdat_dir, pol_dir, eval_dir = out / "demos", out / "sdat", out / "policy", out / "eval"
    timings, info = {}, {"params": p, "tasks": list(task_names), "dummy": dummy}
    t_all = time.time()

    def demos():
        from mint_jax.sim import demos as d

        eps, stats = d.collect(task_names, p["episodes"], seed=seed, noise=p["demo_noise"], progress=progress)
        path = d.write_demos(eps, demos_dir, overwrite=True, progress=progress)
        (path / "expert_stats.json").write_text(json.dumps(stats, indent=2))

    _stage("demos", out, demos_dir / "1.0.0" / "expert_stats.json", demos, timings)
    info["expert"] = json.loads((demos_dir / "1.0.0" / "expert_stats.json").read_text())

    tcfg = tokenizer_preset("sdat_sim_dummy" if dummy else "sdat_sim").with_datasets([str(demos_dir)])
    tcfg = tcfg.replace(steps=p["tokenizer_steps"], checkpoint_every=p["tokenizer_steps"], seed=seed)

    def sdat():
        from mint_jax.train.tokenizer import train

        train(tcfg, sdat_dir, overwrite=True, progress=progress)

    _stage("tokenizer", out, sdat_dir / "eval" / "metrics.json", sdat, timings)

    pcfg = policy_preset("mint30m_sim_dummy" if dummy else "mint30m_sim").with_datasets([str(demos_dir)])
    pcfg = pcfg.replace(steps=p["policy_steps"], checkpoint_every=p["policy_steps"], tokenizer=str(sdat_dir), seed=seed)

    def policy():
        from mint_jax.train.policy import train

        train(pcfg, pol_dir, overwrite=True, progress=progress)

    _stage("policy", out, pol_dir / "eval" / "metrics.json", policy, timings)

    def evaluate():
        from mint_jax.eval.mjx import EvalConfig, Evaluator
        from mint_jax.eval.report import write_all
        from mint_jax.policy.api import Policy

        ecfg = EvalConfig(
            tasks=task_names, num_envs=p["num_envs"], episodes_per_task=p["episodes_per_task"], seed=seed + 1
        )
        ev = Evaluator(Policy.load(pol_dir), ecfg)
        res = ev.run(progress=progress)
        write_all(res, ev.env, eval_dir)

    _stage("evaluation", out, eval_dir / "results.json", evaluate, timings)
    timings["total"] = time.time() - t_all
    info["timings_s"] = timings
    report = write_report(out, info)
    _say(f"report: {report}")
    return info


def _img(path: pathlib.Path, out: pathlib.Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(out)})" if path.exists() else f"*({alt}: not written)*"


def write_report(out: pathlib.Path, info: dict) -> pathlib.Path:
    res = json.loads((out / "eval" / "results.json").read_text())
    tok = json.loads((out / "sdat" / "eval" / "metrics.json").read_text())
    pol = json.loads((out / "policy" / "eval" / "metrics.json").read_text())
    lines = ["# MINT quickstart report", ""]
    if info["dummy"]:
        lines += ["**Dummy run** (seconds-scale smoke test): the numbers below mean nothing.", ""]
    avg = res["average_success"]
    lines += [
        f"Average success over {len(res['tasks'])} tasks: **{100 * avg:.1f}%** "
        f"({'meets' if avg >= 0.8 else 'below'} the 80% goal).",
        "",
        "| task | instruction | success | 95% CI | episodes | mean length | horizon |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, t in res["tasks"].items():
        lines.append(
            f"| {name} | {t['instruction']} | {100 * t['success_rate']:.1f}% | "
            f"{100 * t['ci95'][0]:.0f}–{100 * t['ci95'][1]:.0f}% | {t['episodes']} | "
            f"{t['mean_length']:.0f} | {t['horizon']} |"
        )
    ex = info.get("expert", {})
    lines += [
        "",
        "Scripted experts (demonstrations kept): "
        + ", ".join(f"{k} {v['successes']}/{v['attempts']}" for k, v in ex.items())
        + ".",
        "",
    ]
    lines += ["## Stages", "", "| stage | seconds |", "|---|---|"]
    for k, v in info["timings_s"].items():
        lines.append(f"| {k} | {'(cached)' if v is None else f'{v:.0f}'} |")
    mse = tok.get("reconstruction", {}).get("mse")
    lines += ["", "## Tokenizer (SDAT)", ""]
    if mse is not None:
        lines.append(
            "Partial-reconstruction MSE after scales 1..k (normalised units): " + ", ".join(f"{v:.4f}" for v in mse)
        )
    ex = tok.get("reconstruction", {}).get("explained_per_dim") or {}
    if ex:
        lines.append(
            "Variance explained per action dim by all scales (1 − MSE / variance; ≈ 0 = the tokenizer "
            "ignores that dim): " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in ex.items() if v is not None)
        )
    if "codebook" in tok:
        lines.append(f"Codes used per scale: {tok['codebook'].get('used_codes')}")
    lines += [
        "",
        _img(out / "sdat" / "eval" / "reconstructions.png", out, "per-scale reconstructions"),
        "",
        _img(out / "sdat" / "eval" / "band_energy.png", out, "spectral energy per scale"),
        "",
        "## Policy",
        "",
        "Held-batch metrics (EMA params, greedy): "
        + ", ".join(
            f"{k.removeprefix('eval_')} {v:.3f}"
            for k, v in pol.items()
            if k.startswith("eval_") and isinstance(v, (int, float))
        ),
        "",
        _img(out / "policy" / "eval" / "actions.png", out, "decoded actions vs demonstrations"),
        "",
        "## MJX evaluation",
        "",
        _img(out / "eval" / "success.png", out, "success per task"),
        "",
        _img(out / "eval" / "rollouts.gif", out, "rollouts"),
        "",
        f"Evaluation config: `{json.dumps(res['config'])}`",
        "",
        f"Evaluation timing: `{json.dumps(res['timing'])}`",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def cmd_quickstart(args) -> int:
    info = run(
        args.out,
        tasks=args.task,
        episodes=args.episodes,
        demo_noise=args.demo_noise,
        tokenizer_steps=args.tokenizer_steps,
        policy_steps=args.policy_steps,
        num_envs=args.num_envs,
        episodes_per_task=args.episodes_per_task,
        dummy=args.dummy,
        overwrite=args.overwrite,
        seed=args.seed,
        progress=not args.no_progress,
    )
    res = json.loads((pathlib.Path(args.out) / "eval" / "results.json").read_text())
    print(
        f"mint: quickstart average success {100 * res['average_success']:.1f}% in "
        f"{info['timings_s']['total']:.0f} s -> {pathlib.Path(args.out) / 'report.md'}"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("quickstart", help="demos -> SDAT -> MINT -> MJX evaluation -> report, on this machine")
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--task", action="append", help="task (repeat; default: the default suite)")
    for k, v in DEFAULTS.items():
        p.add_argument("--" + k.replace("_", "-"), type=type(v), default=None, help=f"default {v}")
    p.add_argument("--dummy", action="store_true", help="tiny smoke run (seconds of training)")
    p.add_argument("--overwrite", action="store_true", help="redo every stage")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_quickstart)
