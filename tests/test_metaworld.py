"""MetaWorld end to end on the CPU (`eval/metaworld.py`, `clients/metaworld_client.py`): a real expert episode ->
RLDS read back with 4-D actions; a real episode through the policy server with a MINT checkpoint of those demos'
statistics; the difficulty groups; the bad-input errors. The simulator runs in `.venv-metaworld`
(`make metaworld-env`): these tests skip without it, except under CI (MINT_REQUIRE_FIXTURES=1: a failure)."""

import json
import os
import types

import numpy as np
import pytest

from mint_jax.cli import main
from mint_jax.configs import policy as policy_presets
from mint_jax.configs import tokenizer as tokenizer_presets
from mint_jax.data import Loader, open_dataset
from mint_jax.data.config import DatasetSpec
from mint_jax.errors import ConfigError
from mint_jax.eval import metaworld, remote
from tests.checkpoints import policy_checkpoint, random_policy_checkpoint

TASK = "reach-v3"  # the shortest expert episodes (~35-50 steps)


def _python():
    try:
        return remote.env_python("metaworld")
    except ConfigError as e:
        if os.environ.get("MINT_REQUIRE_FIXTURES") == "1":
            raise
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two real expert episodes of reach-v3 through `mint sim demos --env metaworld`."""
    _python()
    out = tmp_path_factory.mktemp("mw") / "demos"
    args = ["sim", "demos", "--env", "metaworld", "--tasks", TASK, "--episodes-per-task", "2", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    return out


@pytest.fixture(scope="module")
def checkpoint(demos, tmp_path_factory):
    """`mint30m_metaworld_dummy` + `sdat_metaworld_dummy` with random weights and the demos' statistics, as a
    trained run records them (training is tested elsewhere; here: what the server and the client make of it)."""
    from mint_jax.data.stats import compute_norm_stats
    from mint_jax.train.norm_stats import norm_stats_asset

    dcfg = policy_presets.get_preset("mint30m_metaworld_dummy").data.replace(datasets=(DatasetSpec(str(demos)),))
    stats = compute_norm_stats([open_dataset(s) for s in dcfg.datasets], progress=False)
    wd = tmp_path_factory.mktemp("mw_ckpt") / "policy"
    return random_policy_checkpoint(
        wd, "mint30m_metaworld_dummy", "sdat_metaworld_dummy", norm_stats=norm_stats_asset(dcfg, stats)
    )


def test_groups_cover_mt50_exactly_once():
    grouped = [t for tasks in metaworld.GROUPS.values() for t in tasks]
    assert len(grouped) == len(set(grouped)) == 50
    assert [len(t) for t in metaworld.GROUPS.values()] == [28, 11, 6, 5]
    assert set(metaworld.MT10) <= set(grouped)


def test_task_lists_are_metaworlds_own():
    """MT50 = metaworld 3.1.1's 50 tasks, MT10 its MT10 (the client lists them from the package)."""
    (event,) = remote.run_client(_python(), metaworld.CLIENT, ["tasks"])
    assert sorted(event["mt50"]) == list(metaworld.MT50)
    assert event["mt10"] == list(metaworld.MT10)


def test_expert_demos_read_back_with_4d_actions(demos):
    stats = json.loads((demos / "1.0.0" / "expert_stats.json").read_text())
    assert stats["tasks"][TASK] == {"attempts": 2, "successes": 2}
    cfg = metaworld_data(demos).replace(batch_size=4, shuffle=False, repeat=False)
    loader = Loader(cfg, process_index=0, process_count=1)
    assert loader.datasets[0].layout.name == "metaworld" and loader.action_dim == 4
    batch = next(iter(loader))
    assert batch["actions"].shape == (4, 16, 4) and batch["state"].shape == (4, 39)
    assert set(batch["language"]) == {b"reach"}
    g = batch["actions"][..., 3]  # not normalised: the canonical gripper in [0, 1] (reach's expert sends effort 0)
    np.testing.assert_allclose(g, 0.5)
    assert loader.norm_stats[0].metadata["binary_action_dims"] == [3]


def metaworld_data(path):
    from mint_jax.configs import data as data_presets

    return data_presets.metaworld().replace(datasets=(DatasetSpec(str(path)),))


def test_an_episode_through_the_server(checkpoint, tmp_path, capsys):
    """`mint eval metaworld` with the dummy checkpoint: one real reach-v3 episode (capped at 24 steps) through the
    openpi client, 4 actions executed per chunk; results.json by group."""
    out = tmp_path / "eval"
    args = ["eval", "metaworld", "--checkpoint", str(checkpoint), "--tasks", TASK, "--episodes", "1", "--out", str(out)]
    assert main([*args, "--max-steps", "24", "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    task = res["tasks"][TASK]
    assert task["episodes"] == 1 and 1 <= task["mean_length"] <= 24
    assert list(res["groups"]) == ["easy"] and res["groups"]["easy"]["tasks"] == [TASK]
    assert res["average_over_groups"] == task["success_rate"]
    assert res["server"]["action_dim"] == 4
    assert res["settings"]["replan_every"] == 4
    assert (out / "success.png").exists() and "| Easy | 1 |" in (out / "report.md").read_text()
    assert "MetaWorld average over groups" in capsys.readouterr().out


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_unknown_task(tmp_path, capsys):
    args = ["eval", "metaworld", "--checkpoint", str(tmp_path), "--tasks", "pick-plaice-v3", "--out", str(tmp_path)]
    assert main(args) == 2
    assert "unknown MetaWorld task 'pick-plaice-v3'" in _one_error_line(capsys)
    args = ["sim", "demos", "--env", "metaworld", "--tasks", "mt51", "--episodes-per-task", "1", "--out", str(tmp_path)]
    assert main(args) == 2
    assert "unknown MetaWorld task 'mt51'" in _one_error_line(capsys)


def test_missing_checkpoint(tmp_path, capsys):
    _python()
    args = ["eval", "metaworld", "--checkpoint", str(tmp_path / "nope"), "--tasks", "mt10", "--out", str(tmp_path)]
    assert main(args) == 2
    assert "nope: no such checkpoint directory" in _one_error_line(capsys)


def test_a_7d_checkpoint_is_refused_before_any_simulation(tmp_path, capsys):
    _python()
    pcfg = policy_presets.get_preset("mint30m_sim_dummy").policy
    scfg = tokenizer_presets.get_preset("sdat_sim_dummy").sdat
    wd = policy_checkpoint(tmp_path / "pol", pcfg, scfg, state_dim=16)
    args = ["eval", "metaworld", "--checkpoint", str(wd), "--tasks", TASK, "--out", str(tmp_path / "eval")]
    assert main(args) == 2
    assert "the checkpoint's actions have 7 dims; MetaWorld takes 4" in _one_error_line(capsys)
    assert not (tmp_path / "eval").exists()


def test_a_state_of_another_size_is_refused():
    policy = types.SimpleNamespace(
        sdat_cfg=types.SimpleNamespace(action_dim=4),
        normalizer=types.SimpleNamespace(state_dim=16),
        cfg=types.SimpleNamespace(context=types.SimpleNamespace(state_dim=16, vision="none", cameras=())),
    )
    with pytest.raises(ConfigError, match="the checkpoint's state has 16 dims; MetaWorld's observation has 39"):
        metaworld.check_policy(policy)
