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

# The stages in order, each with the stages it is made from (the pipeline's inputs and this report's check): the
# policy trained on the demonstrations, recovery demonstrations from its closed loop (`eval/recovery.py`), the
# policy refined on both, the evaluation of the refined one. `PLAIN`: without the recovery round (its episodes 0).
UPSTREAM = {
    "demos": (),
    "tokenizer": ("demos",),
    "policy": ("demos", "tokenizer"),
    "recovery": ("policy",),
    "refine": ("demos", "tokenizer", "policy", "recovery"),
    "evaluation": ("refine",),
}
PLAIN = {"demos": (), "tokenizer": ("demos",), "policy": ("demos", "tokenizer"), "evaluation": ("policy",)}


def chain(recovery: bool) -> dict[str, tuple[str, ...]]:
    """The stages and their upstream stages of a run with or without the recovery round."""
    return UPSTREAM if recovery else PLAIN


def final_policy(upstream: dict[str, tuple[str, ...]]) -> str:
    """The stage whose checkpoint the evaluation runs ('refine', or 'policy' without the recovery round)."""
    return upstream["evaluation"][0]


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


def check_chain(records: dict, upstream: dict | None = None) -> None:
    """Every stage of `upstream` (default: the chain with the recovery round where `records` has a recovery stage)
    complete and made from the upstream records it names."""
    upstream = upstream or chain("recovery" in records)
    for name, ups in upstream.items():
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


def _metrics(outputs: dict) -> str:
    return ", ".join(
        f"{k.removeprefix('eval_')} {v:.3f}"
        for k, v in outputs["eval"].items()
        if k.startswith("eval_") and isinstance(v, (int, float))
    )


def _policy_lines(out: pathlib.Path, recs: dict, upstream: dict, tok_ckpt: str) -> list[str]:
    """The policy trained on the demonstrations and, with the recovery round, its recovery demonstrations and the
    refined policy: each checkpoint with its held-batch metrics and its actions figure."""
    pol = recs["policy"]["outputs"]
    lines = [
        f"Checkpoint `{pol['checkpoint']}` (step {pol['step']}, tokenizer `{tok_ckpt}`, on the demonstrations); "
        f"held-batch metrics (EMA params, greedy): {_metrics(pol)}",
        "",
        _img(out / "policy" / "eval" / "actions.png", out, f"decoded actions vs demonstrations, {pol['checkpoint']}"),
        "",
    ]
    if "recovery" not in upstream:
        return lines
    rec, ref = recs["recovery"]["outputs"], recs["refine"]["outputs"]
    lines += [
        f"Recovery demonstrations `{rec['dataset']}` (the policy `{pol['checkpoint']}` drove each episode for a random "
        "number of steps, the scripted expert finished it; successful continuations kept): "
        + ", ".join(
            f"{k} {v['successes']}/{v['attempts']} (switch at step {v['mean_switch_step']:.0f} on average)"
            for k, v in rec["expert"].items()
        )
        + ".",
        "",
        f"Refined: checkpoint `{ref['checkpoint']}` (step {ref['step']}, from `{pol['checkpoint']}`, on the "
        f"demonstrations and the recovery demonstrations); held-batch metrics on held frames of both datasets (so "
        f"not comparable with the first policy's): {_metrics(ref)}",
        "",
        _img(out / "refine" / "eval" / "actions.png", out, f"decoded actions vs demonstrations, {ref['checkpoint']}"),
        "",
    ]
    return lines


def write_report(out: pathlib.Path, info: dict) -> pathlib.Path:
    out, recs = pathlib.Path(out), info["records"]
    upstream = chain(info["params"].get("recovery_episodes", 0) > 0)
    check_chain(recs, upstream)
    final = final_policy(upstream)
    res = json.loads((out / "eval" / "results.json").read_text())
    tok, pol, ev = recs["tokenizer"]["outputs"], recs[final]["outputs"], recs["evaluation"]["outputs"]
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
    for name in upstream:
        r = recs[name]
        made = ", ".join(f"{u} {r['inputs'][u]}" for u in upstream[name]) or "—"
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
    ]
    lines += _policy_lines(out, recs, upstream, tok_ckpt)
    lines += [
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
