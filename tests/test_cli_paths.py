"""Command paths the other files leave out: `mint data inspect` on the fixtures, unknown splits and bad
slices, fewer episodes than hosts, `mint sim demos` as a command (one lift episode, in a subprocess:
MJX on CPU needs its XLA flag before jax is imported) and what it refuses, and the checks of
`mint eval mjx` before any rollout (checkpoint, policy kind, tasks, env counts, injection demos) on
stand-in checkpoints (`tests/checkpoints.py`), plus how `EvalConfig` shares episodes over the envs."""

import dataclasses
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
@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos") / "lift"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "mint_jax.cli",
            "sim",
            "demos",
            "--task",
            "lift",
            "--episodes",
            "1",
            "--batch-envs",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return out, r.stdout


def test_sim_demos_command(demos):
    from mint_jax.sim.demos import read_demos

    out, stdout = demos
    m = re.search(r"mint: wrote 1 demonstrations \((\d+) steps\) to (\S+); expert successes: lift 1/1", stdout)
    assert m and m.group(2) == str(out / "1.0.0"), stdout
    assert json.loads((out / "1.0.0" / "expert_stats.json").read_text()) == {"lift": {"attempts": 1, "successes": 1}}
    ds = open_dataset(DatasetSpec(str(out)))
    assert ds.layout.name == "mint_sim" and ds.source.num_episodes == 1 and ds.state_dim == tasks.STATE_DIM
    actions = read_demos(out, ["lift"])["lift"]
    assert actions.shape == (int(m.group(1)), 7) and np.isfinite(actions).all()


def test_sim_demos_refuses_an_existing_dataset_before_rolling_out(demos, capsys):
    out, _ = demos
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


def test_eval_inject_demos_without_the_task(sim_policy, demos, tmp_path, capsys):
    out, _ = demos  # lift only
    assert (
        _eval(
            sim_policy, tmp_path / "eval", "--task", "push", "--num-envs", "1", "--inject", "--inject-demos", str(out)
        )
        == 2
    )
    assert f"{out / '1.0.0'}: no demonstration of task(s) ['push']" in _one_error_line(capsys)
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
