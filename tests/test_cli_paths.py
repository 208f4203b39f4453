"""Command paths the other files leave out: `mint data inspect` on the fixtures, unknown splits and bad
slices, fewer episodes than hosts; `mint sim demos` as a command (one lift episode in a subprocess, as MJX
on CPU needs its XLA flag before jax is imported: slow tier; and in this process with the rollouts stood
in) and what it refuses; the checks of `mint eval mjx` before any rollout (checkpoint, policy kind,
tasks, env counts, injection demos) on stand-in checkpoints (`tests/checkpoints.py`); how `EvalConfig`
shares episodes over the envs."""

import contextlib
import dataclasses
import io
import json
import math
import re
import subprocess
import sys

import jax  # noqa: F401  (imported first: `mint sim|eval` in this process then leave XLA_FLAGS alone)
import numpy as np
import pytest
from PIL import Image

from configs.policy import get_preset as policy_preset
from configs.tokenizer import get_preset as tokenizer_preset
from mint_jax.cli import main
from mint_jax.data import DataConfig, DatasetSpec, Loader, open_dataset
from mint_jax.errors import DataError
from mint_jax.eval.mjx import EvalConfig
from mint_jax.sim import tasks
from tests.checkpoints import policy_checkpoint
from tests.fixtures import REPO_ROOT, rlds_path


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mint: error: ") and "Traceback" not in err, err
    return lines[0]


def _episode_lengths(root, split="train") -> list[int]:
    """Steps per episode, read with TFDS directly (not through mint_jax.data)."""
    from mint_jax.data._tf import tfds

    builder = tfds.builder_from_directory(str(root / "1.0.0"))
    return [len(list(ep["steps"])) for ep in tfds.as_numpy(builder.as_dataset(split=split))]


# ------------------------------------------------------------------ mint data inspect
def test_data_inspect_text_and_plot(tmp_path, capsys, monkeypatch):
    root = rlds_path("libero_10_no_noops")
    lengths = _episode_lengths(root)
    monkeypatch.chdir(tmp_path)  # the default plot path is ./<dataset>_<split>_inspect.png
    assert main(["data", "inspect", "--dataset", str(root)]) == 0
    out = capsys.readouterr().out
    assert f"liber_o10 (libero layout) at {root}/1.0.0, split 'train'" in out
    assert (
        f"episodes {len(lengths)}, steps {sum(lengths)}, frames {sum(lengths)} "
        f"(episode length {min(lengths)}-{max(lengths)}, mean {np.mean(lengths):.1f}); 2 files"
    ) in out
    assert "state dim 8" in out and "steps/observation/image" in out and "(256, 256, 3) jpeg" in out
    assert "6 instructions, e.g.:" in out
    png = tmp_path / "liber_o10_train_inspect.png"
    assert f"plot: {png.name}" in out
    with Image.open(png) as im:
        px = np.asarray(im.convert("RGB"))
    assert min(px.shape[:2]) > 100 and px.std() > 10  # frames and action curves, not a blank canvas


def test_data_inspect_json_of_a_slice(capsys):
    root = rlds_path("bridge_dataset")
    lengths = _episode_lengths(root, "train[:3]")
    assert main(["data", "inspect", "--dataset", str(root), "--split", "train[:3]", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert (info["dataset"], info["split"], info["layout"]) == ("bridge_dataset", "train[:3]", "bridge")
    assert info["num_episodes"] == 3 and info["num_steps"] == sum(lengths)
    assert info["num_frames"] == sum(lengths) - 3  # Bridge's last step is a null action: dropped
    assert info["state_dim"] == 7 and info["features"]["steps/action"]["shape"] == [7]


# ------------------------------------------------------------------ splits and hosts
@pytest.mark.parametrize(
    "split,needle",
    [
        ("validation", "no split 'validation' (available: ['train'])"),
        ("train[:abc]", "bad split 'train[:abc]': Error parsing split 'train[:abc]'"),
        ("train[:200%]", "percent slice boundaries should be in [-100, 100]"),
        ("train[10:20]", "bad split 'train[10:20]': Requested slice [10:20] incompatible with 6 examples"),
        ("train[5:2]", "empty dataset: split 'train[5:2]' has no episodes"),
    ],
)
def test_unknown_split_or_bad_slice(tmp_path, capsys, split, needle):
    root = rlds_path("libero_10_no_noops")
    out = tmp_path / "stats.json"
    assert main(["data", "stats", "--dataset", str(root), "--split", split, "--out", str(out)]) == 2
    line = _one_error_line(capsys)  # TFDS's message spans lines; ours is one
    assert f"{root}/1.0.0: " in line and needle in line, line
    assert not out.exists()


@pytest.mark.parametrize("split", ["val", "train[:2]"])  # 2 files but 2 episodes / a slice of 2 episodes
def test_fewer_episodes_than_hosts(split):
    root = rlds_path("bridge_dataset")
    cfg = DataConfig(
        datasets=(DatasetSpec(str(root), split=split),),
        horizon=4,
        batch_size=3,
        actions_only=True,
        normalization="none",
        repeat=False,
        shuffle=False,
    )
    with pytest.raises(DataError, match=re.escape(f"split '{split}' has 2 episodes, fewer than the 3 hosts")) as e:
        Loader(cfg, process_index=1, process_count=3)
    assert str(root) in str(e.value)
    # the same split on 2 hosts: one episode each, together all of it
    ids = [
        {str(x) for b in Loader(cfg.replace(batch_size=2), process_index=i, process_count=2) for x in b["episode_id"]}
        for i in range(2)
    ]
    assert len(ids[0]) == len(ids[1]) == 1 and not ids[0] & ids[1]


# ------------------------------------------------------------------ mint sim demos
@pytest.mark.slow  # MJX compiles (~45 s CPU; 88 s beside other jobs); the in-process test below is the fast one
def test_sim_demos_command(tmp_path):
    """A real tiny run: one lift episode, collected in MJX and written as RLDS."""
    from mint_jax.sim.demos import read_demos

    out = tmp_path / "lift"
    cmd = [sys.executable, "-m", "mint_jax.cli", *"sim demos --task lift --episodes 1 --batch-envs 1".split()]
    r = subprocess.run(
        [*cmd, "--out", str(out), "--no-progress"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    m = re.search(r"mint: wrote 1 demonstrations \((\d+) steps\) to (\S+); expert successes: lift 1/1", r.stdout)
    assert m and m.group(2) == str(out / "1.0.0"), r.stdout
    assert json.loads((out / "1.0.0" / "expert_stats.json").read_text()) == {"lift": {"attempts": 1, "successes": 1}}
    ds = open_dataset(DatasetSpec(str(out)))
    assert ds.layout.name == "mint_sim" and ds.source.num_episodes == 1 and ds.state_dim == tasks.STATE_DIM
    actions = read_demos(out, ["lift"])["lift"]["action"]
    assert actions.shape == (int(m.group(1)), 7) and np.isfinite(actions).all()


def _stand_in_episodes(names) -> list:
    """One deterministic episode per task, as `demos.collect` returns them (the MJX rollout is the
    subprocess test's and tests/test_sim.py's)."""
    from mint_jax.sim.demos import Episode

    eps = []
    for i, name in enumerate(names):
        t, rng = 12 + i, np.random.default_rng(i)
        action = np.concatenate([rng.normal(scale=0.01, size=(t, 6)), np.ones((t, 1))], 1).astype(np.float32)
        eps.append(
            Episode(
                name,
                tasks.get_task(name).instruction,
                rng.normal(size=(t, tasks.STATE_DIM)).astype(np.float32),
                action,
                np.arange(t, dtype=np.int32) % 4,
                np.zeros((t, 9)),
                np.zeros((t, 3)),
            )
        )
    return eps


@pytest.fixture(scope="module")
def stand_in_demos(tmp_path_factory):
    """`mint sim demos` in this process, `demos.collect` replaced by stand-in episodes."""
    from mint_jax.sim import demos as sim_demos

    out, calls, printed = tmp_path_factory.mktemp("demos") / "two", [], io.StringIO()

    def collect(names, episodes_per_task, **kw):
        calls.append((list(names), episodes_per_task, kw))
        return _stand_in_episodes(names), {n: {"attempts": episodes_per_task, "successes": 1} for n in names}

    args = "sim demos --task lift --task push --episodes 2 --seed 3 --batch-envs 4 --noise 0.002 --impl c --no-progress"
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setattr(sim_demos, "collect", collect)
        rc = main([*args.split(), "--out", str(out)])
    return out, rc, printed.getvalue(), calls


def test_sim_demos_command_writes_what_collect_returns(stand_in_demos):
    from mint_jax.sim.demos import read_demos

    out, rc, printed, calls = stand_in_demos
    kw = {"seed": 3, "batch_envs": 4, "noise": 0.002, "progress": False, "impl": "c"}
    assert rc == 0 and calls == [(["lift", "push"], 2, kw)]
    assert printed == (
        f"mint: wrote 2 demonstrations (25 steps) to {out / '1.0.0'}; expert successes: lift 1/2, push 1/2\n"
    )
    stats = {"lift": {"attempts": 2, "successes": 1}, "push": {"attempts": 2, "successes": 1}}
    assert json.loads((out / "1.0.0" / "expert_stats.json").read_text()) == stats
    assert open_dataset(DatasetSpec(str(out))).layout.name == "mint_sim"
    got = read_demos(out, ["lift", "push"])
    for ep in _stand_in_episodes(["lift", "push"]):
        np.testing.assert_array_equal(got[ep.task]["action"], ep.action)
        np.testing.assert_array_equal(got[ep.task]["state"], ep.state)


def test_sim_demos_refuses_an_existing_dataset_before_rolling_out(stand_in_demos, capsys):
    out = stand_in_demos[0]
    before = {f.name: f.stat().st_mtime_ns for f in (out / "1.0.0").iterdir()}
    assert main(["sim", "demos", "--task", "lift", "--episodes", "1", "--out", str(out), "--no-progress"]) == 2
    assert f"{out / '1.0.0'} exists: pass --overwrite to replace it" in _one_error_line(capsys)
    assert {f.name: f.stat().st_mtime_ns for f in (out / "1.0.0").iterdir()} == before


@pytest.mark.filterwarnings("ignore:MJX on XLA.CPU")
@pytest.mark.parametrize(
    "args,needle",
    [
        (["--task", "juggle", "--episodes", "1"], "unknown task 'juggle' (known: lift, "),
        (["--task", "lift", "--episodes", "0"], "episodes_per_task must be >= 1, got 0"),
    ],
)
def test_sim_demos_bad_arguments(tmp_path, capsys, args, needle):
    assert main(["sim", "demos", *args, "--out", str(tmp_path / "d"), "--no-progress"]) == 2
    assert needle in _one_error_line(capsys)
    assert not (tmp_path / "d").exists()


# ------------------------------------------------------------------ mint eval mjx: the checks before rolling out
@pytest.fixture(scope="module")
def sim_cfgs():
    return policy_preset("mint30m_sim_dummy").policy, tokenizer_preset("sdat_sim_dummy").sdat


@pytest.fixture(scope="module")
def sim_policy(tmp_path_factory, sim_cfgs):
    return policy_checkpoint(tmp_path_factory.mktemp("simpol") / "run", *sim_cfgs, state_dim=tasks.STATE_DIM)


def test_sim_demos_recovery_from_a_policy(sim_policy, tmp_path, capsys):
    """`mint sim demos --recovery-from CKPT@STEP`: the checkpoint's policy and the settings reach `collect_recovery`
    (stood in for; tests/test_recovery.py runs the real one), its episodes are written like the expert's."""
    from mint_jax.eval import recovery

    calls = []

    def collect(policy, names, episodes_per_task, **kw):
        calls.append((type(policy).__name__, list(names), episodes_per_task, kw))
        return _stand_in_episodes(names), {n: {"attempts": episodes_per_task, "successes": 1} for n in names}

    out = tmp_path / "rec"
    args = ["sim", "demos", "--task", "lift", "--episodes", "3", "--seed", "5", "--max-switch", "0.4", "--impl", "c"]
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(recovery, "collect_recovery", collect)
        rc = main([*args, "--recovery-from", f"{sim_policy}", "--out", str(out), "--no-progress"])
    assert rc == 0
    kw = {"seed": 5, "max_switch": 0.4, "impl": "c", "progress": False}
    assert calls == [("Policy", ["lift"], 3, kw)]
    assert "mint: wrote 1 demonstrations (12 steps)" in capsys.readouterr().out
    assert open_dataset(DatasetSpec(str(out))).layout.name == "mint_sim"
    bad = [*args, "--noise", "0.002", "--recovery-from", str(sim_policy), "--out", str(tmp_path / "bad")]
    assert main([*bad, "--no-progress"]) == 2
    assert "--noise is for the expert's own demonstrations" in _one_error_line(capsys)


def _eval(checkpoint, out, *extra) -> int:
    return main(["eval", "mjx", "--checkpoint", str(checkpoint), "--out", str(out), "--no-progress", *extra])


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--task", "juggle"], "unknown task 'juggle' (known: lift, "),
        (["--task", "lift", "--task", "push", "--num-envs", "1"], "num_envs 1 < the 2 tasks ['lift', 'push']"),
        (["--task", "lift", "--num-envs", "0"], "num_envs 0, episodes_per_task 50, replan_every 1 and segment 20 must"),
        (["--task", "lift", "--episodes-per-task", "0"], "episodes_per_task 0"),
        (["--task", "lift", "--inject", "--actor", "expert"], "inject needs actor='policy'"),
        (["--task", "lift", "--inject-demos", "/demos"], "--inject-demos needs --inject"),
    ],
)
def test_eval_refuses_bad_options(sim_policy, tmp_path, capsys, extra, needle):
    assert _eval(sim_policy, tmp_path / "eval", *extra) == 2
    assert needle in _one_error_line(capsys)
    assert not (tmp_path / "eval").exists()


def test_eval_refuses_a_policy_the_sim_cannot_feed(tmp_path, capsys, sim_cfgs):
    pcfg, scfg = sim_cfgs
    vision = policy_preset("mint30m_dummy")
    cases = [
        (
            (vision.policy, tokenizer_preset("sdat_dummy").sdat, 8),
            f"policy context vision='{vision.policy.context.vision}': `mint eval mjx` feeds the 16-D sim state",
        ),
        (
            (pcfg.replace(context=dataclasses.replace(pcfg.context, state_dim=8)), scfg, 8),
            "policy state_dim 8 < the sim state's 16",
        ),
        ((pcfg, scfg, 8), "the policy's norm stats have a 8-D state, the sim's is 16-D"),
    ]
    for i, ((p, s, state_dim), needle) in enumerate(cases):
        wd = policy_checkpoint(tmp_path / f"run{i}", p, s, state_dim=state_dim)
        assert _eval(wd, tmp_path / "eval", "--task", "lift", "--num-envs", "1") == 2
        assert needle in _one_error_line(capsys)
    assert not (tmp_path / "eval").exists()


def test_eval_inject_demos_without_the_task(sim_policy, stand_in_demos, tmp_path, capsys):
    out = stand_in_demos[0]  # lift and push
    extra = ["--task", "place", "--num-envs", "1", "--inject", "--inject-demos", str(out)]
    assert _eval(sim_policy, tmp_path / "eval", *extra) == 2
    assert f"{out / '1.0.0'}: no demonstration of task(s) ['place']" in _one_error_line(capsys)
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize("n_tasks,num_envs,episodes", [(3, 4, 4), (4, 6, 3), (3, 8, 5), (2, 4, 3), (4, 4, 2)])
def test_every_task_gets_its_episodes(n_tasks, num_envs, episodes):
    """The envs are dealt to the tasks in turn; when the tasks do not divide the envs, the task with the
    fewest envs must still finish `episodes_per_task` (with ceil(tasks * episodes / envs) per env it did
    not: 3 tasks on 4 envs, 4 episodes each, gave the last two tasks 3)."""
    names = tuple(tasks.DEFAULT_SUITE[:n_tasks])
    cfg = EvalConfig(tasks=names, num_envs=num_envs, episodes_per_task=episodes, env_batch=num_envs)
    envs_per_task = np.bincount(cfg.task_of_env(), minlength=n_tasks)
    assert envs_per_task.sum() == cfg.total_envs == num_envs and envs_per_task.min() >= 1
    counted = envs_per_task * cfg.episodes_per_env
    assert counted.min() >= episodes, counted
    assert envs_per_task.min() * (cfg.episodes_per_env - 1) < episodes  # and no more than that needs
    if num_envs % n_tasks == 0:  # where the tasks divide the envs, as before
        assert cfg.episodes_per_env == math.ceil(n_tasks * episodes / num_envs)


def test_stand_in_sim_policy_is_valid(sim_policy, sim_cfgs):
    """The stand-in passes every check above, so each refusal there comes from what its case changes."""
    from mint_jax.eval.mjx import _check_policy
    from mint_jax.policy.api import Policy, load_policy

    *_, assets = load_policy(sim_policy)
    assert len(assets["norm_stats"]["norm_stats"]["state"]["mean"]) == tasks.STATE_DIM
    p = Policy.load(sim_policy)
    assert p.cfg == sim_cfgs[0]
    _check_policy(p)  # raises on a policy the sim cannot feed
