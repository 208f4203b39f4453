"""The main job end to end at test size: `mint quickstart --dummy` (demos in MJX -> SDAT -> MINT policy
-> batched MJX evaluation -> report). It runs as a subprocess because MJX on CPU needs an XLA flag
set before jax is imported (the `mint` command sets it)."""

import json
import os
import subprocess
import sys

import numpy as np

from mint_jax.train.lifecycle import SIGNAL_AT_STEP
from tests.fixtures import REPO_ROOT


def _quickstart(out, *extra, signal_at=None, timeout=1500):
    env = {k: v for k, v in os.environ.items() if k != SIGNAL_AT_STEP}
    if signal_at:
        env[SIGNAL_AT_STEP] = signal_at
    argv = ["quickstart", "--dummy", "--out", str(out), "--task", "lift", "--task", "push", "--policy-steps", "30"]
    return subprocess.run(
        [sys.executable, "-m", "mint_jax.cli", *argv, "--no-progress", *extra],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _records(out):
    return {p.stem: json.loads(p.read_text()) for p in (out / "stages").glob("*.json")}


def test_quickstart_without_the_recovery_round(tmp_path):
    """`--recovery-episodes 0 --refine-steps 0`: the pipeline of before (demos -> tokenizer -> policy -> evaluation of
    that policy), its report's chain without the recovery stages."""
    out = tmp_path / "plain"
    r = _quickstart(out, "--recovery-episodes", "0", "--refine-steps", "0", timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    recs = _records(out)
    assert set(recs) == {"demos", "tokenizer", "policy", "evaluation"} and all(v["complete"] for v in recs.values())
    ev = recs["evaluation"]
    assert ev["inputs"]["policy"] == recs["policy"]["id"] and "refine" not in ev["inputs"]
    assert recs["evaluation"]["outputs"]["policy_stage"] == "policy"
    report = (out / "report.md").read_text()
    assert "Recovery demonstrations" not in report and report.count("policy/checkpoints/30](") == 3
    assert not (out / "recovery").exists() and not (out / "refine").exists()


def test_quickstart_dummy_end_to_end(tmp_path):
    """Interrupted (SIGTERM through the trainers' step hook) in the tokenizer stage, then in the policy stage,
    each rerun resumes the stage from its checkpoint and nothing downstream of an interrupted stage runs; the
    recovery round (recovery demonstrations from the policy's loop, the policy refined on them) and the evaluation
    of the refined policy follow; the finished report names the checkpoints the stage records hold; a fourth run
    skips every stage."""
    out = tmp_path / "qs"
    # 1: SIGTERM at the tokenizer's step 10 of 20
    r = _quickstart(out, signal_at="10:SIGTERM")
    assert r.returncode == 143, r.stdout[-2000:] + r.stderr[-4000:]
    assert "mint: quickstart stopped in the tokenizer stage (SIGTERM at step 10, checkpoint written)" in r.stdout
    recs = _records(out)
    assert recs["demos"]["complete"] and recs["tokenizer"]["complete"] is False and set(recs) == {"demos", "tokenizer"}
    assert not (out / "policy").exists() and not (out / "report.md").exists()
    assert (out / "sdat" / "checkpoints" / "10").is_dir()

    # 2: the tokenizer resumes at 10 and finishes; SIGTERM at the policy's step 25 of 30
    r = _quickstart(out, signal_at="25:SIGTERM")
    assert r.returncode == 143, r.stdout[-2000:] + r.stderr[-4000:]
    assert "demos: done earlier" in r.stdout and "tokenizer: resuming the interrupted run" in r.stdout
    assert "resuming" in r.stdout and "from step 10" in r.stdout
    recs = _records(out)
    assert recs["tokenizer"]["complete"] and recs["tokenizer"]["outputs"]["step"] == 20
    assert recs["policy"]["complete"] is False and "evaluation" not in recs
    assert recs["policy"]["inputs"]["tokenizer"] == recs["tokenizer"]["id"]
    assert not (out / "eval").exists()

    # 3: the policy resumes at 25, then the evaluation and the report
    r = _quickstart(out)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert "policy: resuming the interrupted run" in r.stdout and "from step 25" in r.stdout
    # the CPU named first, and the evaluation's time at this machine's pace once the policy stage has run
    assert "[quickstart] this machine: " in r.stdout and "the remaining stages ≈ " in r.stdout, r.stdout[-2000:]
    recs = _records(out)
    stages = ("demos", "tokenizer", "policy", "recovery", "refine", "evaluation")
    assert set(recs) == set(stages) and all(recs[k]["complete"] for k in stages)
    assert recs["policy"]["outputs"]["step"] == 30 and recs["recovery"]["inputs"]["policy"] == recs["policy"]["id"]
    assert recs["recovery"]["outputs"]["policy_checkpoint_step"] == 30
    expert = recs["recovery"]["outputs"]["expert"]
    assert set(expert) == {"lift", "push"} and all(v["attempts"] == 1 for v in expert.values())
    ref = recs["refine"]
    assert ref["inputs"]["recovery"] == recs["recovery"]["id"] and ref["inputs"]["policy"] == recs["policy"]["id"]
    assert ref["inputs"]["config"]["init_from"] == "OUT/policy@30" and ref["outputs"]["step"] == 10
    datasets = ref["inputs"]["config"]["data"]["datasets"]
    assert [d["path"] for d in datasets] == ["OUT/demos", "OUT/recovery"]  # paths inside the run folder: OUT/...
    assert {d["norm_stats"] for d in datasets} == {None}  # statistics over both
    assert recs["evaluation"]["inputs"]["refine"] == ref["id"] and "policy" not in recs["evaluation"]["inputs"]
    assert recs["evaluation"]["outputs"]["policy_stage"] == "refine"
    assert recs["evaluation"]["outputs"]["policy_checkpoint_step"] == 10
    res = json.loads((out / "eval" / "results.json").read_text())
    assert set(res["tasks"]) == {"lift", "push"}
    for t in res["tasks"].values():
        assert t["episodes"] >= 1 and 0.0 <= t["success_rate"] <= 1.0
        assert 0 < t["mean_length"] <= t["horizon"]
        lo, hi = t["ci95"]
        assert 0.0 <= lo <= t["success_rate"] <= hi <= 1.0
    assert res["timing"]["timed_control_steps"] > 0
    report = (out / "report.md").read_text()
    assert "| lift |" in report and "| push |" in report and "Dummy run" in report
    assert "s on " in report.split("Total this run: ")[1].split("\n")[0]  # the machine the stages ran on
    assert "Variance explained per action dim" not in report and "variance explained per action dim" in report
    assert "pos[1]" in report
    for ckpt in ("sdat/checkpoints/20", "policy/checkpoints/30", "refine/checkpoints/10"):  # every figure names its
        assert f"`{ckpt}`" in report  # checkpoint
    assert report.count("policy/checkpoints/30](") == 1 and report.count("sdat/checkpoints/20](") == 2
    assert report.count("refine/checkpoints/10](") == 3  # its actions, the success plot, the rollouts
    assert "Recovery demonstrations `recovery/1.0.0`" in report
    for name in stages:
        assert recs[name]["id"] in report
    for f in (
        "eval/success.png",
        "sdat/eval/reconstructions.png",
        "sdat/eval/band_energy.png",
        "policy/eval/actions.png",
        "refine/eval/actions.png",
    ):
        assert (out / f).stat().st_size > 1000, f
        assert f"]({f})" in report  # the report links every figure it shows
    gif = out / "eval" / "rollouts.gif"
    assert gif.exists() and gif.stat().st_size > 1000
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames > 1

    # 4: everything done: every stage skipped, the same records
    r2 = _quickstart(out, timeout=600)
    assert r2.returncode == 0 and r2.stdout.count("done earlier") >= 6, r2.stdout[-2000:]
    assert _records(out) == recs

    # 5: one more evaluation of the same policy (`run(evaluations=...)`, how `mint ablate`'s evaluation-only
    # variants reuse a trained policy): only it runs, made from the refined policy's record
    code = (
        "from mint_jax.sim.flags import cpu_mjx_flags; cpu_mjx_flags()\n"
        "import sys; from mint_jax.quickstart import pipeline\n"
        "pipeline.run(sys.argv[1], tasks=['lift', 'push'], params={'policy_steps': 30}, dummy=True, progress=False, "
        "evaluations={'none': {'ensemble': 'none'}})"
    )
    r6 = subprocess.run(
        [sys.executable, "-c", code, str(out)], cwd=REPO_ROOT, capture_output=True, text=True, timeout=900
    )
    assert r6.returncode == 0, r6.stdout[-2000:] + r6.stderr[-4000:]
    recs6 = _records(out)
    assert {k: recs6[k] for k in recs} == recs  # nothing else redone
    extra = recs6["evaluation_none"]
    assert (
        extra["complete"]
        and extra["inputs"]["refine"] == recs["refine"]["id"]
        and extra["inputs"]["ensemble"] == "none"
    )
    assert json.loads((out / "eval_none" / "results.json").read_text())["config"]["ensemble"] == "none"

    # one-shot intent injection as an eval mode: the quickstart's policy, its own demo of `lift`
    inj = tmp_path / "inject"
    r3 = subprocess.run(
        [
            sys.executable,
            "-m",
            "mint_jax.cli",
            "eval",
            "mjx",
            "--checkpoint",
            str(out / "policy"),
            "--task",
            "lift",
            "--num-envs",
            "2",
            "--episodes-per-task",
            "1",
            "--inject",
            "--inject-demos",
            str(out / "demos"),
            "--out",
            str(inj),
            "--no-progress",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r3.returncode == 0, r3.stdout[-2000:] + r3.stderr[-4000:]
    res = json.loads((inj / "results.json").read_text())
    assert res["config"]["inject"] and res["tasks"]["lift"]["episodes"] == 2
    from mint_jax.policy.api import Policy
    from mint_jax.policy.injection import IntentInjector
    from mint_jax.sim.demos import read_demos

    policy = Policy.load(out / "policy")
    demo = read_demos(out / "demos", ["lift"])["lift"]["action"]
    want = np.asarray(IntentInjector.from_demo(policy, demo).tokens[0])  # (T, n_1) per demo step
    for rec in res["recorded"]:
        got = np.asarray(rec["intent_tokens"])
        assert rec["task"] == "lift" and len(got) == rec["length"] > 0
        # the planned s1 tokens are the demo's, time-aligned (held at its last step past its end)
        np.testing.assert_array_equal(got, want[np.minimum(np.arange(len(got)), len(want) - 1)])

    # the oracle actor: with no ensembling the expert's chunk, planned in a copy of the (deterministic) env
    # and executed for 4 steps before the next plan, is exactly the expert's own closed-loop actions, so it
    # solves what the expert solves; the policy side plans only on every 4th step (recorded s1 tokens)
    orc = tmp_path / "oracle"
    r4 = subprocess.run(
        [
            sys.executable,
            "-m",
            "mint_jax.cli",
            "eval",
            "mjx",
            "--checkpoint",
            str(out / "policy"),
            "--task",
            "lift",
            "--num-envs",
            "2",
            "--episodes-per-task",
            "1",
            "--actor",
            "expert",
            "--ensemble",
            "none",
            "--replan-every",
            "4",
            "--out",
            str(orc),
            "--no-progress",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r4.returncode == 0, r4.stdout[-2000:] + r4.stderr[-4000:]
    res = json.loads((orc / "results.json").read_text())
    assert res["config"]["actor"] == "expert" and res["config"]["replan_every"] == 4
    assert res["tasks"]["lift"]["episodes"] == 2
    assert res["tasks"]["lift"]["success_rate"] == 1.0, res["tasks"]
    for rec in res["recorded"]:
        toks = np.asarray(rec["intent_tokens"])[:, 0]
        planned = np.arange(len(toks)) % 4 == 0
        assert len(toks) == rec["length"] > 4 and (toks[planned] >= 0).all() and (toks[~planned] == -1).all(), toks

    # the tokenizer oracle: the same chunks through the checkpoint's SDAT round trip; its planned s1
    # tokens are codebook indices
    r5 = subprocess.run(
        [
            sys.executable,
            "-m",
            "mint_jax.cli",
            "eval",
            "mjx",
            "--checkpoint",
            str(out / "policy"),
            "--task",
            "lift",
            "--num-envs",
            "1",
            "--episodes-per-task",
            "1",
            "--actor",
            "expert_sdat",
            "--out",
            str(orc / "sdat"),
            "--no-progress",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r5.returncode == 0, r5.stdout[-2000:] + r5.stderr[-4000:]
    res = json.loads((orc / "sdat" / "results.json").read_text())
    assert res["config"]["actor"] == "expert_sdat" and res["tasks"]["lift"]["episodes"] == 1
    toks = np.asarray(res["recorded"][0]["intent_tokens"])
    assert len(toks) == res["recorded"][0]["length"] > 0
    assert ((toks >= 0) & (toks < policy.sdat_cfg.codebook_size)).all()
