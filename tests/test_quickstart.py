"""The main job end to end at test size: `mint quickstart --dummy` (demos in MJX -> SDAT -> MINT policy
-> batched MJX evaluation -> report). It runs as a subprocess because MJX on CPU needs an XLA flag
set before jax is imported (the `mint` command sets it)."""

import json
import subprocess
import sys

from tests.fixtures import REPO_ROOT


def test_quickstart_dummy_end_to_end(tmp_path):
    out = tmp_path / "qs"
    r = subprocess.run([sys.executable, "-m", "mint_jax.cli", "quickstart", "--dummy", "--out", str(out),
                        "--task", "lift", "--task", "push", "--no-progress"],
                       cwd=REPO_ROOT, capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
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
    for f in ("eval/success.png", "sdat/eval/reconstructions.png", "sdat/eval/band_energy.png",
              "policy/eval/actions.png"):
        assert (out / f).stat().st_size > 1000, f
    gif = out / "eval" / "rollouts.gif"
    assert gif.exists() and gif.stat().st_size > 1000
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames > 1
    # cached stages: a second run only rewrites the report
    r2 = subprocess.run([sys.executable, "-m", "mint_jax.cli", "quickstart", "--dummy", "--out", str(out),
                         "--task", "lift", "--task", "push", "--no-progress"],
                        cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0 and r2.stdout.count("skipped") == 4, r2.stdout[-2000:]
