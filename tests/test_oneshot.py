"""The one-shot transfer study (`quickstart/oneshot.py`, `mint ablate --study oneshot`): pooling per group and the
verdicts, the report, a run folder seeded from another skipping the copied stages, and the study end to end at
dummy size (two pipelines, the held-out demonstrations, the fine-tuning, five evaluations; slow tier)."""

import json
import re
import subprocess
import sys

import pytest

from mint_jax.eval.report import wilson
from mint_jax.quickstart import oneshot
from mint_jax.quickstart import stages as st
from tests.fixtures import REPO_ROOT


def _outcome(rates: dict[str, float], n: int = 24) -> dict:
    return {t: {"successes": round(rates.get(t, 0.0) * n), "episodes": n} for t in oneshot.HELD_OUT}


def test_groups_pool_over_seeds_and_the_verdicts_follow_the_intervals(tmp_path):
    high = {t: 0.9 for t in oneshot.HELD_OUT}
    results = {
        "inject_zero": {0: _outcome(high), 1: _outcome(high)},
        "replay": {0: _outcome({}), 1: _outcome({"place_green": 0.5})},  # far below: holds
        "finetune": {0: _outcome(high), 1: _outcome(high)},  # the same: not distinguishable
        "language": {0: _outcome({t: 1.0 for t in oneshot.HELD_OUT})},
        "inject": {},  # not run
    }
    s = oneshot.summarise(results, 2, 60.0)
    z = s["variants"]["inject_zero"]
    new_layout = z["groups"]["new_layout"]
    assert (new_layout["successes"], new_layout["episodes"]) == (2 * 3 * round(0.9 * 24), 2 * 3 * 24)
    assert new_layout["ci95"] == list(wilson(new_layout["successes"], new_layout["episodes"]))
    r = s["variants"]["replay"]
    assert r["groups"]["new_task"]["successes"] == 12 and r["seeds"]["1"]["new_task"] == 0.25
    assert r["average"] == pytest.approx((12 / 96 + 0 + 0) / 3)  # the mean over the groups, as the paper's
    assert r["paper"] == {"new_task": 0.28, "new_layout": 0.12, "extended_horizon": 0.04}
    assert s["verdicts"]["replay"] == {g: "holds" for g in (*oneshot.GROUPS, "all")}
    assert set(s["verdicts"]["finetune"].values()) == {"not distinguishable at this sample size"}
    assert s["verdicts"]["language"]["all"] == "does not hold" and "inject" not in s["verdicts"]
    report = oneshot.write_report(s, tmp_path)
    text = report.read_text()
    assert "| `replay` | 12 [" in text and "(28)" in text and "| `inject` |" in text and "not run" in text
    assert (tmp_path / "success.png").stat().st_size > 1000


def test_a_seeded_run_folder_skips_the_copied_stages(tmp_path):
    """`stages.seed_run` copies the demos and tokenizer folders and their records: the records name `OUT/...` paths,
    so the copy's stages are 'done'; a folder with records of its own is left alone."""
    src, dst = tmp_path / "language", tmp_path / "zero"
    for name, folder in (("demos", "demos"), ("tokenizer", "sdat")):
        stage = st.Stage(name, src / folder, {"data": str(src / "demos"), "seed": 0}, lambda resume, f=folder: {})
        st.run_stage(stage, src / "stages", say=lambda m: None)
        (src / folder / "weights.bin").write_bytes(b"\0" * 8)
    st.seed_run(src, dst, ("demos", "tokenizer"), ("demos", "sdat"))
    for name, folder in (("demos", "demos"), ("tokenizer", "sdat")):
        stage = st.Stage(name, dst / folder, {"data": str(dst / "demos"), "seed": 0}, None)
        assert st.status(stage, dst / "stages") == "done"
        assert (dst / folder / "weights.bin").read_bytes() == b"\0" * 8
    (dst / "sdat" / "weights.bin").unlink()
    st.seed_run(src, dst, ("demos", "tokenizer"), ("demos", "sdat"))  # records there already: nothing is copied again
    assert not (dst / "sdat" / "weights.bin").exists()


def test_oneshot_dummy_end_to_end(tmp_path):
    """`mint ablate --study oneshot --seeds 1 --dummy`: the language and the language-free pipelines (the second
    reusing the first's demos and tokenizer), the held-out demonstrations, the fine-tuning from the language policy
    with its statistics, five evaluations on the six held-out tasks, the report; a second run skips everything."""

    def ablate():
        argv = ["ablate", "--study", "oneshot", "--seeds", "1", "--dummy", "--out", str(tmp_path), "--no-progress"]
        r = subprocess.run(
            [sys.executable, "-m", "mint_jax.cli", *argv], cwd=REPO_ROOT, capture_output=True, text=True, timeout=1500
        )
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        return r.stdout

    ablate()
    root = tmp_path / "oneshot" / "seed0"
    recs = {
        run: {p.stem: json.loads(p.read_text()) for p in (root / run / "stages").glob("*.json")}
        for run in ("language", "zero", ".")
    }
    for name in ("demos", "tokenizer"):  # copied, not redone
        assert recs["zero"][name]["id"] == recs["language"][name]["id"]
        assert recs["zero"][name]["started"] == recs["language"][name]["started"]
    assert recs["zero"]["policy"]["inputs"]["config"]["policy"]["context"]["text"] == "none"
    assert recs["language"]["policy"]["inputs"]["config"]["policy"]["context"]["text"] == "bytes"
    ft = recs["."]["finetune"]["inputs"]
    assert ft["config"]["init_from"] == "OUT/language/refine@10" and ft["language"] == recs["language"]["refine"]["id"]
    assert {s["norm_stats"] for s in ft["config"]["data"]["datasets"]} == {"OUT/language/refine/norm_stats.json"}
    assert [s["path"] for s in ft["config"]["data"]["datasets"]] == ["OUT/demos"]
    for v, (policy, fields, _) in oneshot.VARIANTS.items():
        rec = recs["."][f"eval_{v}"]
        assert set(rec["outputs"]["tasks"]) == set(oneshot.HELD_OUT)
        assert all(t["episodes"] == 1 for t in rec["outputs"]["tasks"].values())
        made_from = recs["."]["finetune"]["id"] if policy == "finetune" else recs[policy]["refine"]["id"]
        assert rec["inputs"][policy] == made_from and rec["inputs"]["demos"] == recs["."]["demos"]["id"]
        assert all(rec["inputs"][k] == x for k, x in fields.items()), (v, rec["inputs"])
        assert (root / f"eval_{v}" / "results.json").exists()
    config = {v: json.loads((root / f"eval_{v}" / "results.json").read_text())["config"] for v in oneshot.VARIANTS}
    assert config["replay"]["actor"] == "replay" and config["inject_zero"]["inject"]
    assert {c["layout_jitter"] for c in config.values()} == {oneshot.LAYOUT_JITTER}  # around each demo's scene
    summary = json.loads((tmp_path / "oneshot" / "study.json").read_text())
    assert set(summary["variants"]) == set(oneshot.VARIANTS)
    assert set(summary["verdicts"]) == set(oneshot.VARIANTS) - {"inject_zero"}
    assert (tmp_path / "oneshot" / "report.md").exists() and (tmp_path / "oneshot" / "success.png").exists()
    out = ablate()  # everything done: 6 + 6 pipeline stages and the study's 7 skipped, none run
    assert len(re.findall(r": done earlier \(", out)) == 19 and not re.search(
        r"^\[(quickstart|oneshot)\] \w+ \.\.\.$", out, re.M
    )


def test_a_held_out_task_the_expert_failed_is_retried_on_the_next_seed():
    from types import SimpleNamespace

    from mint_jax.errors import ConfigError
    from mint_jax.eval.mjx import demo_seed

    calls = []

    def collect(tasks, n, *, seed, progress):  # the expert fails stack_far at the first seed, succeeds on attempt 3
        calls.append((tuple(tasks), n, seed))
        ok = [t for t in tasks if t != "stack_far" or seed != demo_seed(3)]
        eps = [SimpleNamespace(task=t, attempt=i) for i in range(n) for t in ok if t != "stack_far" or i >= 2]
        return eps, {t: {"attempts": n, "successes": sum(e.task == t for e in eps)} for t in tasks}

    eps, stats = oneshot.held_out_demos(2, collect)
    assert calls == [(oneshot.HELD_OUT, 1, demo_seed(3)), (("stack_far",), oneshot.RETRIES, demo_seed(3) + 1)]
    assert [e.task for e in eps] == [t for t in oneshot.HELD_OUT if t != "stack_far"] + ["stack_far"]
    assert eps[-1].attempt == 2 and stats["stack_far"]["successes"] == 0
    assert stats["stack_far (retried)"] == {"attempts": oneshot.RETRIES, "successes": oneshot.RETRIES - 2}

    def never(tasks, n, *, seed, progress):
        return [], {t: {"attempts": n, "successes": 0} for t in tasks}

    with pytest.raises(ConfigError, match=r"failed the held-out task\(s\) \['lift_far'"):
        oneshot.held_out_demos(0, never)
