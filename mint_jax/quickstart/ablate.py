"""`mint ablate`: the paper's ablations (its LIBERO-Long table) as studies on the quickstart's MJX suite.

    mint ablate --study scales|horizon|objective|ensemble|oneshot [--seeds 3] [--out runs/ablate] [--variants A,B]
                [--dummy]

A study is variants x seeds, each a quickstart pipeline (`pipeline.run`: MJX demos -> SDAT -> MINT policy -> its
recovery round, unless `--recovery-episodes 0 --refine-steps 0` -> MJX evaluation) with the variant's `--set`
overrides on `sdat_sim` / `mint30m_sim`, under OUT/STUDY/VARIANT/seedS. Variants that only change the evaluation (the
ensembles) evaluate the first variant's policy again (`evaluations=`), so they train once per seed. Every run keeps
its stage records, so a study stopped anywhere resumes where it was (`mint ablate` again). A variant whose configs
equal a finished run's of the same seed under OUT (a default restated: `horizon`'s `h8` is `scales`' `s1_2_4`) starts
as a copy of it (`same_run`), its stages skipped where their inputs match. OUT/STUDY/study.json is
rewritten after each run and the report at the end: OUT/STUDY/report.md (success per variant and seed, pooled 95%
Wilson intervals, the paper's figure, a verdict per pair against the paper's choice) and success.png.

The verdict for "the paper's variant P beats V" (P = the one MINT uses): *holds* when P's interval lies above V's,
*does not hold* when V's lies above P's, *not distinguishable at this sample size* otherwise. The paper's figures
are LIBERO-Long success (%); ours are the MJX suite's (lift / place / push / stack), so only orderings compare.
The one-shot study (held-out tasks, one demonstration each) has its own runs and report: `quickstart/oneshot.py`.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from mint_jax.errors import ConfigError
from mint_jax.files import atomic_write_text, figure, save_figure
from mint_jax.quickstart import stages as st


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    paper: float | None  # the paper's LIBERO-Long success (%), None where the paper has no such row
    tokenizer: tuple[str, ...] = ()  # `--set` texts on sdat_sim
    policy: tuple[str, ...] = ()  # on mint30m_sim
    evaluation: dict | None = None  # an evaluation-only variant: EvalConfig fields, on the first variant's policy


@dataclasses.dataclass(frozen=True)
class Study:
    name: str
    claim: str
    best: str  # the variant MINT uses (the paper's choice)
    variants: tuple[Variant, ...]
    not_run: str = ""  # the paper's variants this suite cannot express, and why

    def __post_init__(self):
        names = [v.name for v in self.variants]
        if self.best not in names or len(set(names)) != len(names):
            raise ConfigError(f"study {self.name}: variants {names} must be distinct and include {self.best!r}")
        if self.variants[0].evaluation is not None:
            raise ConfigError(f"study {self.name}: the first variant must train (evaluation-only ones reuse it)")


def _scales(s: str, h: int | None = None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    tok, pol = [f"sdat.scales={s}"], [f"policy.scales={s}"]
    if h is not None:
        tok += [f"sdat.horizon={h}", f"data.horizon={h}"]
        pol += [f"data.horizon={h}"]
    return tuple(tok), tuple(pol)


STUDIES = {
    "scales": Study(
        "scales",
        "multi-scale tokens help: (1, 2, 4) beats coarser scale lists",
        "s1_2_4",
        (
            Variant("s1_2_4", 93.6, *_scales("1,2,4")),
            Variant("s1_4", 78.4, *_scales("1,4")),
            Variant("s1_2_3_4", 92.2, *_scales("1,2,3,4")),
        ),
        "(1) 42.8 (SDAT needs >= 2 scales ending at the latent length) and (1, 2, 4, 6, 8) 88.6 (8 latent steps; "
        "the quickstart's H = 8 has 4)",
    ),
    "horizon": Study(
        "horizon",
        "a 16-step chunk beats shorter and longer ones",
        "h16",
        (
            Variant("h8", 80.6, *_scales("1,2,4", 8)),
            Variant("h16", 93.2, *_scales("1,2,4,8", 16)),
            Variant("h32", 86.6, *_scales("1,2,4,8,16", 32)),
        ),
        "64 steps 87.4 (a 2-core run of the quickstart's size cannot train it); the finest scale is the latent "
        "length, H / 2 here",
    ),
    "objective": Study(
        "objective",
        "scale-wise spectral supervision beats terminal and time-domain objectives",
        "scalewise_l1",
        (
            Variant("scalewise_l1", 93.4, ("sdat.spectral_loss=l1",)),
            Variant("terminal_time", 87.8, ("sdat.w_dct=0",)),
            Variant("scalewise_time", 82.8, ("sdat.spectral_loss=mse",)),
            Variant("scalewise_band", None, ("sdat.spectral_loss=band",)),
        ),
        "+ terminal spectral 88.2 (our spectral term is scale-wise only). With the release's orthonormal DCT its "
        "'spectral' MSE is the time-domain MSE (Parseval), so MINT's row is taken as a truly spectral form (L1 on "
        "the coefficients); which form the paper used is not stated",
    ),
    "ensemble": Study(
        "ensemble",
        "intent-based ensembling beats temporal (ACT), action-based (CogACT) and none",
        "intent",
        (
            Variant("intent", 93.2),
            Variant("temporal", 89.2, evaluation={"ensemble": "temporal"}),
            Variant("action", 90.4, evaluation={"ensemble": "action"}),
            Variant("none", 85.8, evaluation={"ensemble": "none"}),
        ),
    ),
}


def get_study(name: str) -> Study:
    if name not in STUDIES:
        raise ConfigError(f"unknown study {name!r}; known: {', '.join(STUDIES)}, oneshot")
    return STUDIES[name]


def _say(msg: str):
    print(f"[ablate] {msg}", flush=True)


def run_study(
    study: Study,
    out,
    seeds: int = 3,
    *,
    dummy: bool = False,
    params: dict | None = None,
    runner=None,
    progress: bool = True,
    variants: tuple[str, ...] | None = None,
) -> dict:
    """Every variant x seed of `study` under OUT/STUDY (done runs are skipped, a stopped one resumes); returns the
    summary written to study.json and the report. `variants`: only these (with the paper's choice; the rest are
    'not run' in the report); `runner`: `pipeline.run`'s signature (tests pass another)."""
    from mint_jax.quickstart import pipeline

    runner = runner or pipeline.run
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    chosen = _chosen(study, variants)
    root = pathlib.Path(out) / study.name
    trained = [v for i, v in enumerate(study.variants) if v.evaluation is None and (i == 0 or v.name in chosen)]
    extra = {v.name: v.evaluation for v in study.variants if v.evaluation is not None and v.name in chosen}
    runs: dict[str, dict] = {v.name: {} for v in study.variants}
    t0 = time.time()
    for seed in range(seeds):
        for i, v in enumerate(trained):
            where = root / v.name / f"seed{seed}"
            _say(f"{study.name}: {v.name}, seed {seed} -> {where}")
            twin = same_run(pathlib.Path(out), where, v, seed, params=params, dummy=dummy)
            if twin is not None:
                _say(f"{v.name} trains as {twin} did (the same configs): its stages are copied from there")
                st.seed_run(twin, where, MAIN_STAGES, MAIN_DIRS)
            info = runner(
                where,
                params=params,
                dummy=dummy,
                seed=seed,
                progress=progress,
                tokenizer_set=v.tokenizer,
                policy_set=v.policy,
                evaluations=extra if i == 0 else None,
            )
            if v.name in chosen:
                runs[v.name][seed] = _outcome(info, "evaluation", where)
            for name in extra if i == 0 else ():
                runs[name][seed] = _outcome(info, f"evaluation_{name}", where)
            summary = summarise(study, runs, seeds, time.time() - t0)
            atomic_write_text(root / "study.json", json.dumps(summary, indent=2))
    report = write_report(study, summary, root)
    _say(f"report: {report}")
    return summary


def _chosen(study: Study, variants: tuple[str, ...] | None) -> set[str]:
    names = [v.name for v in study.variants]
    if variants is None:
        return set(names)
    unknown = [v for v in variants if v not in names]
    if unknown:
        raise ConfigError(
            f"--variants: {', '.join(unknown)} not in study {study.name} (its variants: {', '.join(names)})"
        )
    if study.best not in variants:
        raise ConfigError(f"--variants must include {study.best!r}, the paper's choice every verdict compares with")
    return set(variants)


MAIN_STAGES = ("demos", "tokenizer", "policy", "recovery", "refine", "evaluation")
MAIN_DIRS = ("demos", "sdat", "policy", "recovery", "refine", "eval")


def same_run(out: pathlib.Path, where: pathlib.Path, v: Variant, seed: int, **kw) -> pathlib.Path | None:
    """A finished run of seed `seed` under OUT (any study's, e.g. the default pipeline that `scales`' `s1_2_4`,
    `horizon`'s `h8` and `objective`'s `scalewise_time` all are) made with the configs variant `v` would use
    (`pipeline.made_alike`); None when `where` has records of its own or no such run exists."""
    from mint_jax.quickstart import pipeline

    if (where / "stages").exists():
        return None
    for cand in sorted(out.glob(f"*/*/seed{seed}")):
        if cand.resolve() != where.resolve() and pipeline.made_alike(
            cand, where, seed=seed, tokenizer_set=v.tokenizer, policy_set=v.policy, **kw
        ):
            return cand
    return None


def _outcome(info: dict, stage: str, where: pathlib.Path) -> dict:
    rec = info["records"][stage]
    n = info["params"]["episodes_per_task"] * len(info["tasks"])
    avg = rec["outputs"]["average_success"]
    return {
        "success": avg,
        "episodes": n,
        "successes": round(avg * n),
        "run": str(where),
        "stage": stage,
        "policy_step": rec["outputs"]["policy_checkpoint_step"],
        # the time its stages took when they ran (also in an earlier invocation, or in the run it was copied from)
        "stage_seconds": round(sum(r.get("seconds") or 0.0 for r in info["records"].values()), 1),
    }


def summarise(study: Study, runs: dict[str, dict], seeds: int, seconds: float) -> dict:
    """Per variant: each seed's success, the pooled count and its Wilson interval; then the verdicts."""
    from mint_jax.eval.report import beats, wilson

    rows = {}
    for v in study.variants:
        done = runs.get(v.name, {})
        k, n = sum(r["successes"] for r in done.values()), sum(r["episodes"] for r in done.values())
        lo, hi = wilson(k, n) if n else (None, None)
        rows[v.name] = {
            "paper": v.paper,
            "seeds": {str(s): r for s, r in sorted(done.items())},
            "pooled": {"successes": k, "episodes": n, "success": k / n if n else None, "ci95": [lo, hi]},
        }
    best = rows[study.best]["pooled"]
    verdicts = {}
    for name, row in rows.items():
        if name == study.best or row["pooled"]["episodes"] == 0 or best["episodes"] == 0:
            continue
        verdicts[name] = beats(best["ci95"], row["pooled"]["ci95"])
    return {
        "study": study.name,
        "claim": study.claim,
        "best": study.best,
        "seeds": seeds,
        "not_run": study.not_run,
        "variants": rows,
        "verdicts": verdicts,
        "seconds": round(seconds, 1),
        # each distinct run once (evaluation-only variants share their run's records)
        "stage_seconds": round(
            sum(
                {r["run"]: r.get("stage_seconds", 0.0) for row in rows.values() for r in row["seeds"].values()}.values()
            ),
            1,
        ),
    }


def write_report(study: Study, summary: dict, root: pathlib.Path) -> pathlib.Path:
    rows = summary["variants"]
    lines = [
        f"# Ablation: {study.name}",
        "",
        f"Claim (the paper's LIBERO-Long table): {study.claim}.",
        "",
        f"{summary['seeds']} seed(s) per variant on the quickstart's MJX suite; its runs' stages took "
        f"{summary['stage_seconds'] / 60:.1f} min in all ({summary['seconds'] / 60:.1f} min in this invocation).",
        "",
        "| variant | paper (LIBERO-Long %) | ours per seed (%) | ours pooled (%) [95% CI] | verdict vs "
        f"`{study.best}` |",
        "|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        per = ", ".join(f"{100 * r['success']:.1f}" for r in row["seeds"].values()) or "not run"
        p = row["pooled"]
        pooled = (
            f"{100 * p['success']:.1f} [{100 * p['ci95'][0]:.1f}, {100 * p['ci95'][1]:.1f}]" if p["episodes"] else "-"
        )
        paper = "-" if row["paper"] is None else f"{row['paper']:.1f}"
        verdict = "(the paper's choice)" if name == study.best else summary["verdicts"].get(name, "-")
        lines.append(f"| `{name}` | {paper} | {per} | {pooled} | {verdict} |")
    if study.not_run:
        lines += ["", f"Not run here: {study.not_run}."]
    lines += ["", "![success per variant](success.png)", ""]
    _plot(rows, root / "success.png")
    path = root / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def _plot(rows: dict, path: pathlib.Path) -> None:
    fig = figure(1.2 + 1.1 * len(rows), 3.2)
    ax = fig.add_subplot(1, 1, 1)
    for i, row in enumerate(rows.values()):
        p = row["pooled"]
        if p["episodes"]:
            lo, hi = p["ci95"]
            ax.bar(i, 100 * p["success"], color="#4c72b0", width=0.6)
            err = [[max(0.0, 100 * (p["success"] - lo))], [max(0.0, 100 * (hi - p["success"]))]]
            ax.errorbar(i, 100 * p["success"], yerr=err, color="black", capsize=4)
        if row["paper"] is not None:
            ax.plot(i, row["paper"], marker="D", color="#dd8452", linestyle="none")
    ax.set_xticks(range(len(rows)), list(rows), rotation=20)
    ax.set_ylim(0, 100)
    ax.set_ylabel("success (%)")
    ax.set_title("ours (bars, 95% CI) and the paper's LIBERO-Long (diamonds)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)


def cmd_ablate(args) -> int:
    from mint_jax.quickstart import stages as st
    from mint_jax.quickstart.oneshot import run_oneshot

    params = {
        k: getattr(args, k)
        for k in ("episodes", "policy_steps", "tokenizer_steps", "recovery_episodes", "refine_steps")
    }
    kw = dict(dummy=args.dummy, params=params, progress=not args.no_progress)
    if args.study == "oneshot" and args.variants:
        raise ConfigError("--variants: the one-shot study runs all of its methods (it has no variants to choose)")
    try:
        with st.interruptions():
            if args.study == "oneshot":
                s = run_oneshot(args.out, args.seeds, **kw)
            else:
                only = tuple(x for x in args.variants.split(",") if x) if args.variants else None
                s = run_study(get_study(args.study), args.out, args.seeds, variants=only, **kw)
    except st.Interrupted as e:
        print(f"mint: ablation stopped ({e}); `mint ablate --study {args.study}` again resumes it", flush=True)
        return e.exit_code
    for name, v in s["verdicts"].items():
        print(f"mint: {args.study}: {s['best']} vs {name}: {v.get('all', v) if isinstance(v, dict) else v}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("ablate", help="the paper's ablations on the MJX suite: variants x seeds -> report")
    p.add_argument("--study", required=True, choices=sorted([*STUDIES, "oneshot"]))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--out", default="runs/ablate")
    p.add_argument(
        "--variants", default=None, help="comma-separated: run only these of the study's variants (with the paper's)"
    )
    p.add_argument("--episodes", type=int, default=None, help="demonstrations per task (default: the quickstart's)")
    p.add_argument("--tokenizer-steps", type=int, default=None)
    p.add_argument("--policy-steps", type=int, default=None)
    p.add_argument(
        "--recovery-episodes", type=int, default=None, help="the recovery round (0 with --refine-steps 0: none)"
    )
    p.add_argument("--refine-steps", type=int, default=None)
    p.add_argument("--dummy", action="store_true", help="tiny smoke run (seconds of training per variant)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_ablate)
