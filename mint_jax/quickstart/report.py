"""OUT/report.md: the quickstart's results, every figure and number named by the checkpoint it came from.

It is written from the stage records (`quickstart/stages.py`) and refuses a chain that does not hold
(the evaluation not made from the policy checkpoint recorded, ...): the report never mixes runs.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform

from mint_jax.errors import MintError

# The stages in order, each with the stages it is made from (the pipeline's inputs and this report's check)
UPSTREAM = {"demos": (), "tokenizer": ("demos",), "policy": ("demos", "tokenizer"), "evaluation": ("policy",)}


class ReportError(MintError):
    """The stage records under OUT/stages do not form one run."""


def machine_description(cpuinfo: str | None = None) -> str:
    """This computer's CPU as figures should name it: model name, x86 family / model (an "AMD EPYC" can be a Zen 1
    at 2.0 GHz or a Zen 3: the quickstart's stages ran 2.8x slower on the first), clock and cores. `cpuinfo`: the
    text of /proc/cpuinfo (read when None; absent outside Linux)."""
    if cpuinfo is None:
        try:
            cpuinfo = pathlib.Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    info: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
    parts = []
    if info.get("cpu family"):
        parts.append(f"family {info['cpu family']} model {info.get('model', '?')}")
    try:
        parts.append(f"{float(info['cpu MHz']) / 1000:.1f} GHz")
    except (KeyError, ValueError):
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    parts.append(f"{cores} cores")
    return f"{info.get('model name') or platform.processor() or platform.machine()} ({', '.join(parts)})"


def check_chain(records: dict) -> None:
    """Every stage complete and made from the upstream records it names."""
    for name, ups in UPSTREAM.items():
        rec = records.get(name)
        if not rec or not rec.get("complete"):
            raise ReportError(f"stage '{name}' has no complete record; run `mint quickstart` to finish it")
        for u in ups:
            if rec["inputs"].get(u) != records[u]["id"]:
                raise ReportError(
                    f"stage '{name}' was made from {u} {rec['inputs'].get(u)}, not the current {u} "
                    f"{records[u]['id']}; run `mint quickstart` to redo it"
                )


def _img(path: pathlib.Path, out: pathlib.Path, alt: str) -> str:
    return f"![{alt}]({path.relative_to(out)})" if path.exists() else f"*({alt}: not written)*"


def write_report(out: pathlib.Path, info: dict) -> pathlib.Path:
    out, recs = pathlib.Path(out), info["records"]
    check_chain(recs)
    res = json.loads((out / "eval" / "results.json").read_text())
    tok, pol, ev = recs["tokenizer"]["outputs"], recs["policy"]["outputs"], recs["evaluation"]["outputs"]
    tok_ckpt, pol_ckpt = tok["checkpoint"], pol["checkpoint"]
    lines = ["# MINT quickstart report", ""]
    if info["dummy"]:
        lines += ["**Dummy run** (seconds-scale smoke test): the numbers below mean nothing.", ""]
    avg = ev["average_success"]
    lines += [
        f"Average success over {len(res['tasks'])} tasks: **{100 * avg:.1f}%** "
        f"({'meets' if avg >= 0.85 else 'below'} the 85% goal), policy checkpoint `{pol_ckpt}` "
        f"(evaluation seed {res['config']['seed']}).",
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
    ex = recs["demos"]["outputs"].get("expert", {})
    lines += [
        "",
        f"Demonstrations `{recs['demos']['outputs']['dataset']}`, scripted experts (successful episodes kept): "
        + ", ".join(f"{k} {v['successes']}/{v['attempts']}" for k, v in ex.items())
        + ".",
        "",
        "## Stages",
        "",
        "| stage | this run | seconds | id | made from |",
        "|---|---|---|---|---|",
    ]
    for name in UPSTREAM:
        r = recs[name]
        made = ", ".join(f"{u} {r['inputs'][u]}" for u in UPSTREAM[name]) or "—"
        lines.append(
            f"| {name} | {'done earlier' if r.get('skipped') else 'ran'} | {r['seconds']:.0f} | {r['id']} | {made} |"
        )
    total = info["timings_s"].get("total")
    lines += [
        "",
        f"Total this run: {total:.0f} s on {machine_description()} (records: `stages/*.json`)."
        if total is not None
        else "",
        "",
    ]

    m = tok["eval"]
    lines += ["## Tokenizer (SDAT)", "", f"Checkpoint `{tok_ckpt}` (step {tok['step']}), on held chunks:", ""]
    mse = m.get("reconstruction", {}).get("mse")
    if mse is not None:
        lines.append(
            "- partial-reconstruction MSE after scales 1..k (normalised units): " + ", ".join(f"{v:.4f}" for v in mse)
        )
    explained = m.get("reconstruction", {}).get("explained_per_dim") or {}
    kept = {k: v for k, v in explained.items() if v is not None}
    if explained:
        lines.append(
            "- variance explained per action dim by all scales (1 − MSE / variance; ≈ 0 = the tokenizer ignores "
            "that dim): "
            + ", ".join(f"{k} {v[-1]:.2f}" for k, v in kept.items())
            + (
                f" ({len(explained) - len(kept)} dims constant in the data, not scored)"
                if len(kept) < len(explained)
                else ""
            )
        )
    if "codebook" in m:
        lines.append(f"- codes used per scale: {m['codebook'].get('used_codes')}")
    lines += [
        "",
        _img(out / "sdat" / "eval" / "reconstructions.png", out, f"per-scale reconstructions, {tok_ckpt}"),
        "",
        _img(out / "sdat" / "eval" / "band_energy.png", out, f"spectral energy per scale, {tok_ckpt}"),
        "",
        "## Policy",
        "",
        f"Checkpoint `{pol_ckpt}` (step {pol['step']}, tokenizer `{tok_ckpt}`); held-batch metrics (EMA params, "
        "greedy): "
        + ", ".join(
            f"{k.removeprefix('eval_')} {v:.3f}"
            for k, v in pol["eval"].items()
            if k.startswith("eval_") and isinstance(v, (int, float))
        ),
        "",
        _img(out / "policy" / "eval" / "actions.png", out, f"decoded actions vs demonstrations, {pol_ckpt}"),
        "",
        "## MJX evaluation",
        "",
        f"Policy `{pol_ckpt}` in closed loop.",
        "",
        _img(out / "eval" / "success.png", out, f"success per task, {pol_ckpt}"),
        "",
        _img(out / "eval" / "rollouts.gif", out, f"rollouts, {pol_ckpt}"),
        "",
        f"Evaluation config: `{json.dumps(res['config'])}`",
        "",
        f"Evaluation timing: `{json.dumps(res['timing'])}`",
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
