"""`mint ablate --study oneshot`: the paper's one-shot transfer table on held-out variants of the MJX tasks.

    mint ablate --study oneshot [--seeds 3] [--out runs/ablate] [--dummy]

The paper (its one-shot table, LIBERO-90 without LIVING ROOM 1-3) gives each method one demonstration of each
evaluation task: *replay* plays it back, *fine-tune* trains the language-conditioned MINT-30M on it, *intent
injection* (MINT-Zero-30M, trained without language) forces its s1 tokens while the policy generates the rest.
Here the training suite is the quickstart's (lift / place / push / stack) and the held-out tasks (`sim/tasks.py`)
are grouped as the paper's columns (`GROUPS`): a new task (the green cube as the object), a new layout (objects
beyond the training range) and an extended horizon (lift, then place).

Per seed S, under OUT/oneshot/seedS:

    language/   the quickstart pipeline of seed S (`pipeline.run`): the language-conditioned policy
    zero/       the same demonstrations and tokenizer (copied from language/, so their stages are skipped), the
                policy trained without language (`policy.context.text=none`): MINT-Zero
    demos/      one expert demonstration per held-out task (seed `eval.mjx.demo_seed(S + 1)`), the one every
                method gets
    finetune/   the language policy trained `FINETUNE_STEPS` more steps on those demonstrations alone (its own
                normalisation statistics, so the demonstrations are read as the policy reads every state)
    eval_V/     variant V on the held-out tasks (`VARIANTS`; evaluation seed S + 1, `episodes_per_task` each),
                every episode around its task's demonstration's layout (objects within +- `LAYOUT_JITTER`)

Every step is a stage with a record (`quickstart/stages.py`), so a stopped study resumes where it was. Rows
beyond the paper's: `language` (the language policy with the held-out instruction, no demonstration) and `inject`
(the language policy with injection). OUT/oneshot/report.md: success per variant and group (pooled over seeds, 95%
Wilson intervals) beside the paper's, and a verdict for MINT's `inject_zero` against each other row; success.png.
"""

from __future__ import annotations

import json
import pathlib
import time

from mint_jax.errors import ConfigError
from mint_jax.files import atomic_write_text, figure, save_figure
from mint_jax.quickstart import stages as st

GROUPS = {
    "new_task": ("place_green", "stack_green"),
    "new_layout": ("lift_far", "place_far", "stack_far"),
    "extended_horizon": ("lift_then_place",),
}
HELD_OUT = tuple(t for ts in GROUPS.values() for t in ts)
# variant -> (the policy it evaluates, EvalConfig fields, the paper's new task / new layout / extended horizon)
VARIANTS = {
    "replay": ("language", {"actor": "replay"}, (0.28, 0.12, 0.04)),
    "finetune": ("finetune", {}, (0.42, 0.08, 0.00)),
    "inject_zero": ("zero", {"inject": True}, (0.90, 0.68, 0.72)),
    "language": ("language", {}, None),
    "inject": ("language", {"inject": True}, None),
}
BEST = "inject_zero"  # MINT's (the paper's choice)
ZERO_SET = ("policy.context.text=none",)
FINETUNE_STEPS = 300
RETRIES = 8  # more expert attempts at a held-out task whose first demonstration failed
# every held-out episode starts at its demonstration's layout, each object moved by up to +- this (m): the paper's
# demonstration comes from the evaluation scene (LIBERO's init states vary a few cm around it); from a random layout
# a demonstration's motions (and its s1 tokens) point the wrong way (2026-12-25: every method at 0-5% except the
# language policy on lift_then_place, docs/results.md)
LAYOUT_JITTER = 0.02


def _say(msg: str):
    print(f"[oneshot] {msg}", flush=True)


def _final(info: dict, where: pathlib.Path) -> tuple[pathlib.Path, int, str]:
    """(workdir, step, record id) of a pipeline run's final policy (the refined one unless it had no recovery)."""
    name = "refine" if "refine" in info["records"] else "policy"
    rec = info["records"][name]
    return where / pathlib.Path(rec["outputs"]["checkpoint"]).parents[1], rec["outputs"]["step"], rec["id"]


def run_oneshot(
    out,
    seeds: int = 3,
    *,
    dummy: bool = False,
    params: dict | None = None,
    runner=None,
    progress: bool = True,
) -> dict:
    """Every seed's runs, demonstrations, fine-tuning and evaluations (module docstring); -> the summary written to
    OUT/oneshot/study.json (after each seed) and the report."""
    from mint_jax.quickstart import pipeline

    runner = runner or pipeline.run
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    root = pathlib.Path(out) / "oneshot"
    results: dict[str, dict] = {v: {} for v in VARIANTS}
    t0 = time.time()
    for seed in range(seeds):
        where = root / f"seed{seed}"
        _say(f"seed {seed}: the language-conditioned policy -> {where / 'language'}")
        lang = runner(where / "language", params=params, dummy=dummy, seed=seed, progress=progress)
        st.seed_run(where / "language", where / "zero", ("demos", "tokenizer"), ("demos", "sdat"))
        _say(f"seed {seed}: the policy without language (MINT-Zero) -> {where / 'zero'}")
        zero = runner(where / "zero", params=params, dummy=dummy, seed=seed, progress=progress, policy_set=ZERO_SET)
        policies = {"language": _final(lang, where / "language"), "zero": _final(zero, where / "zero")}
        for name, res in _held_out(where, seed, lang["params"], policies, dummy, progress).items():
            results[name][seed] = res
        summary = summarise(results, seeds, time.time() - t0, _finetune_steps(dummy))
        atomic_write_text(root / "study.json", json.dumps(summary, indent=2))
    report = write_report(summary, root)
    _say(f"report: {report}")
    return summary


def held_out_demos(seed: int, collect) -> tuple[list, dict]:
    """One expert demonstration per held-out task (`collect`: `sim.demos.collect`): the first attempt at seed
    `demo_seed(seed + 1)`; where the expert failed that layout, the first success of `RETRIES` more (the next seed)."""
    from mint_jax.eval.mjx import demo_seed

    eps, stats = collect(HELD_OUT, 1, seed=demo_seed(seed + 1), progress=False)
    missing = sorted(set(HELD_OUT) - {e.task for e in eps})
    if missing:
        more, more_stats = collect(missing, RETRIES, seed=demo_seed(seed + 1) + 1, progress=False)
        eps = eps + [next(e for e in more if e.task == t) for t in missing if any(e.task == t for e in more)]
        stats = {**stats, **{f"{t} (retried)": v for t, v in more_stats.items()}}
    missing = sorted(set(HELD_OUT) - {e.task for e in eps})
    if missing:
        raise ConfigError(
            f"the scripted expert failed the held-out task(s) {missing} in 1 + {RETRIES} attempts (seed "
            f"{demo_seed(seed + 1)}): no demonstration to transfer from"
        )
    return eps, stats


def _finetune_steps(dummy: bool) -> int:
    return 5 if dummy else FINETUNE_STEPS


def _held_out(where: pathlib.Path, seed: int, p: dict, policies: dict, dummy: bool, progress: bool) -> dict:
    """The demonstrations, the fine-tuning and the evaluations of one seed, as stages; -> {variant: outcome}."""
    from mint_jax.configs.policy import get_preset
    from mint_jax.eval.mjx import demo_seed

    records = where / "stages"
    dirs = {"demos": where / "demos", "finetune": where / "finetune"}
    info: dict = {"records": {}}
    n = len(HELD_OUT) * p["episodes_per_task"]
    eval_params = dict(
        tasks=list(HELD_OUT), num_envs=n, episodes_per_task=p["episodes_per_task"], seed=seed + 1,
        layout_jitter=LAYOUT_JITTER,
    )  # fmt: skip
    lang_dir, lang_step, lang_id = policies["language"]
    steps = _finetune_steps(dummy)

    def demos(resume: bool) -> dict:
        from mint_jax.sim import demos as d

        eps, stats = held_out_demos(seed, d.collect)
        path = d.write_demos(eps, dirs["demos"], overwrite=True, progress=False)
        return {"dataset": str(path), "files": st.digest_files(path), "expert": stats}

    def ft_cfg():
        base = "mint30m_sim_dummy" if dummy else "mint30m_sim"
        cfg = get_preset(base).with_datasets([str(dirs["demos"])]).with_norm_stats(lang_dir / "norm_stats.json")
        return cfg.replace(
            steps=steps,
            checkpoint_every=steps,
            tokenizer=str(where / "language" / "sdat"),
            init_from=f"{lang_dir}@{lang_step}",
            seed=seed,
        )

    def finetune(resume: bool) -> dict:
        from mint_jax.train.policy import train

        s = train(ft_cfg(), dirs["finetune"], resume=resume, overwrite=not resume, progress=progress)
        return {"checkpoint": str(dirs["finetune"] / "checkpoints" / str(s["step"])), "step": s["step"]}

    def evaluate(variant: str):
        policy_name, fields, _ = VARIANTS[variant]

        def go(resume: bool) -> dict:
            from mint_jax.eval.mjx import EvalConfig, Evaluator
            from mint_jax.eval.report import write_all
            from mint_jax.policy.api import Policy
            from mint_jax.sim.demos import read_demos

            if policy_name == "finetune":
                workdir, step = dirs["finetune"], info["records"]["finetune"]["outputs"]["step"]
            else:
                workdir, step, _ = policies[policy_name]
            cfg = EvalConfig(**{**eval_params, **fields, "tasks": HELD_OUT})
            demos = read_demos(dirs["demos"], HELD_OUT)  # the layouts, the injected s1 tokens, the replayed actions
            ev = Evaluator(Policy.load(workdir, step=step), cfg, demos=demos)
            res = ev.run(progress=progress)
            write_all(res, ev.env, where / f"eval_{variant}")
            return {
                "policy": str(workdir),
                "step": step,
                "tasks": {t: {k: r[k] for k in ("successes", "episodes")} for t, r in res["tasks"].items()},
            }

        return go

    def upstream(name: str) -> dict:
        rec = info["records"].get(name) or st.read_record(st.record_path(records, name)) or {}
        return {name: rec.get("id") if rec.get("complete") else None}

    policy_ids = {"language": lang_id, "zero": policies["zero"][2]}
    plan = [
        ("demos", lambda: {"tasks": list(HELD_OUT), "seed": demo_seed(seed + 1)}, demos, False),
        ("finetune", lambda: {"config": ft_cfg().to_dict(), "language": lang_id, **upstream("demos")}, finetune, True),
    ]

    def made_from(policy_name: str) -> dict:  # read when the stage's inputs are, after the stages before it ran
        return upstream("finetune") if policy_name == "finetune" else {policy_name: policy_ids[policy_name]}

    for v, (policy_name, fields, _) in VARIANTS.items():
        inputs = lambda f=fields, p=policy_name: {**eval_params, **f, **made_from(p), **upstream("demos")}  # noqa: E731
        plan.append((f"eval_{v}", inputs, evaluate(v), False))
    out = {}
    for name, inputs, fn, resumable in plan:
        stage_dir = dirs.get(name, where / name)
        done_file = {"demos": "1.0.0", "finetune": "eval/metrics.json"}.get(name, "results.json")
        present = lambda d=stage_dir, f=done_file: (d / f).exists()  # noqa: E731
        rec = st.run_stage(st.Stage(name, stage_dir, inputs(), fn, present, resumable), records, say=_say)
        info["records"][name] = rec
        if name.startswith("eval_"):
            out[name.removeprefix("eval_")] = rec["outputs"]["tasks"]
    return out


def summarise(results: dict[str, dict], seeds: int, seconds: float, finetune_steps: int = FINETUNE_STEPS) -> dict:
    """Per variant and group (and all held-out episodes): successes pooled over the seeds done, Wilson 95%; per seed
    the group rates; the average over the groups, as the paper's; verdicts of `BEST` against each other variant."""
    from mint_jax.eval.report import beats, wilson

    def pooled(per_seed: dict, tasks) -> dict:
        k = sum(r[t]["successes"] for r in per_seed.values() for t in tasks)
        n = sum(r[t]["episodes"] for r in per_seed.values() for t in tasks)
        lo, hi = wilson(k, n) if n else (None, None)
        return {"successes": k, "episodes": n, "success": k / n if n else None, "ci95": [lo, hi]}

    rows = {}
    for v, (_, _, paper) in VARIANTS.items():
        done = results.get(v, {})
        groups = {g: pooled(done, ts) for g, ts in GROUPS.items()}
        rates = [x["success"] for x in groups.values()]
        rows[v] = {
            "paper": dict(zip(GROUPS, paper)) if paper else None,
            "groups": groups,
            "all": pooled(done, HELD_OUT),
            "average": sum(rates) / len(rates) if done else None,
            "seeds": {
                str(s): {
                    g: sum(r[t]["successes"] for t in ts) / sum(r[t]["episodes"] for t in ts)
                    for g, ts in GROUPS.items()
                }
                for s, r in sorted(done.items())
            },
        }
    verdicts = {}
    for v, row in rows.items():
        if v == BEST or not row["all"]["episodes"] or not rows[BEST]["all"]["episodes"]:
            continue
        verdicts[v] = {g: beats(rows[BEST]["groups"][g]["ci95"], row["groups"][g]["ci95"]) for g in GROUPS}
        verdicts[v]["all"] = beats(rows[BEST]["all"]["ci95"], row["all"]["ci95"])
    return {"study": "oneshot", "best": BEST, "seeds": seeds, "variants": rows, "verdicts": verdicts,
            "finetune_steps": finetune_steps, "seconds": round(seconds, 1)}  # fmt: skip


def write_report(summary: dict, root: pathlib.Path) -> pathlib.Path:
    pct = lambda x: "-" if x is None else f"{100 * x:.0f}"  # noqa: E731
    rows = summary["variants"]
    groups = "; ".join(f"{g.replace('_', ' ')}: {', '.join(ts)}" for g, ts in GROUPS.items())
    lines = [
        "# One-shot transfer",
        "",
        "Claim (the paper's one-shot table, success rates on LIBERO-90's held-out scenes): intent injection "
        "(MINT-Zero) transfers from one demonstration far better than replaying it or fine-tuning on it "
        "(average 0.77 against 0.11 and 0.17).",
        "",
        f"Held-out MJX tasks: {groups}. "
        f"One expert demonstration per task; {summary['seeds']} seed(s) (each a quickstart pipeline); "
        f"{summary['seconds'] / 60:.1f} min. Ours: success (%) pooled over the seeds [95% CI]; the paper's in "
        "parentheses.",
        "",
        "| variant | " + " | ".join(g.replace("_", " ") for g in GROUPS) + " | average | all episodes | verdict vs "
        f"`{summary['best']}` (all) |",
        "|---|" + "---|" * (len(GROUPS) + 3),
    ]
    for v, row in rows.items():
        cells = []
        for g, x in row["groups"].items():
            paper = f" ({pct(row['paper'][g])})" if row["paper"] else ""
            ci = f" [{pct(x['ci95'][0])}, {pct(x['ci95'][1])}]" if x["episodes"] else ""
            cells.append(f"{pct(x['success'])}{ci}{paper}")
        a = row["all"]
        verdict = "(the paper's choice)" if v == summary["best"] else summary["verdicts"].get(v, {}).get("all", "-")
        avg_paper = f" ({pct(sum(row['paper'].values()) / len(GROUPS))})" if row["paper"] else ""
        lines.append(
            f"| `{v}` | {' | '.join(cells)} | {pct(row['average'])}{avg_paper} | {pct(a['success'])} "
            f"[{pct(a['ci95'][0])}, {pct(a['ci95'][1])}] | {verdict} |"
            if a["episodes"]
            else f"| `{v}` | {' | '.join(cells)} | - | - | not run |"
        )
    lines += [
        "",
        "Variants: `replay` plays the demonstration open loop; `finetune` is the language policy trained "
        f"{summary['finetune_steps']} more steps on the demonstrations; `inject_zero` the policy trained without "
        "language with the demonstration's s1 tokens forced (MINT-Zero); `language` the language policy with the new "
        "instruction alone; `inject` the language policy with the s1 tokens forced. (The paper prints 0.11 as "
        "replay's average of 0.28 / 0.12 / 0.04.)",
        "",
        "![success per variant and group](success.png)",
        "",
    ]
    _plot(rows, root / "success.png")
    path = root / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def _plot(rows: dict, path: pathlib.Path) -> None:
    import numpy as np

    fig = figure(7.5, 3.4)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(GROUPS)
    colors = ("#4c72b0", "#55a868", "#c44e52")
    for j, g in enumerate(GROUPS):
        for i, row in enumerate(rows.values()):
            x, c = i + (j - (len(GROUPS) - 1) / 2) * width, row["groups"][g]
            if c["episodes"]:
                lo, hi = c["ci95"]
                err = [[max(0.0, 100 * (c["success"] - lo))], [max(0.0, 100 * (hi - c["success"]))]]
                ax.bar(x, 100 * c["success"], width, color=colors[j], label=g.replace("_", " ") if i == 0 else None)
                ax.errorbar(x, 100 * c["success"], yerr=err, color="black", capsize=2, linewidth=0.8)
            if row["paper"]:
                ax.plot(x, 100 * row["paper"][g], marker="D", color="#dd8452", linestyle="none", markersize=4)
    ax.set_xticks(np.arange(len(rows)), list(rows))
    ax.set_ylim(0, 118)  # room for the legend above the bars
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("success (%)")
    ax.legend(fontsize=8, loc="upper center", ncol=len(GROUPS), frameon=False)
    ax.set_title("one-shot transfer: ours (bars, 95% CI) and the paper's (diamonds)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
