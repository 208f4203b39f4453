"""Checkpoints and statistics that cannot be used end in one `mint: error:` line (exit 2) naming the
path and what is wrong: tokenizer and policy checkpoints (missing folder, no step, the wrong kind, damaged,
a config this version cannot read or one that does not match), `--resume` of a policy run whose config
changed, and `norm_stats.json` files (`NormStats.load`, `--norm-stats`, the sizes the Loader checks).

The checkpoints are stand-ins (`tests/checkpoints.py`): real configs and assets, a two-number parameter
tree; every path here fails before any weight is read, so nothing is compiled."""

import dataclasses
import json
import os
import shutil

import numpy as np
import pytest

from configs.policy import get_preset as policy_preset
from configs.tokenizer import get_preset as tokenizer_preset
from mint_jax.cli import main
from mint_jax.data import DataConfig, DatasetSpec, Loader
from mint_jax.data.normalize import NormStats, Stats
from mint_jax.errors import DataError, MintError
from mint_jax.policy.api import Policy, PolicyCheckpointError, load_policy
from mint_jax.tokenizer.checkpoint import CheckpointError, load_tokenizer
from tests.checkpoints import DROP, policy_checkpoint, tokenizer_checkpoint
from tests.fixtures import fixtures_root, rlds_path


@pytest.fixture(autouse=True)
def _keep_xla_flags(monkeypatch):
    """`mint eval` adds its MJX flag to XLA_FLAGS when jax is not imported yet: restored after each test."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def _root() -> str:
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


@pytest.fixture(scope="module")
def sdat_cfg():
    return tokenizer_preset("sdat_dummy").sdat


@pytest.fixture(scope="module")
def policy_cfg():
    return policy_preset("mint30m_dummy").policy


@pytest.fixture(scope="module")
def tok(tmp_path_factory, sdat_cfg):
    return tokenizer_checkpoint(tmp_path_factory.mktemp("tok") / "sdat", sdat_cfg)


@pytest.fixture(scope="module")
def pol(tmp_path_factory, policy_cfg, sdat_cfg):
    return policy_checkpoint(tmp_path_factory.mktemp("pol") / "run", policy_cfg, sdat_cfg, state_dim=8, step=1)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mint: error: ") and "Traceback" not in err, err
    return lines[0]


def _encode(checkpoint, tmp_path) -> int:
    np.save(tmp_path / "a.npy", np.zeros((2, 8, 7), np.float32))
    return main(
        [
            "tokenizer",
            "encode",
            "--checkpoint",
            str(checkpoint),
            "--actions",
            str(tmp_path / "a.npy"),
            "--out",
            str(tmp_path / "t.npz"),
        ]
    )


# ------------------------------------------------------------------ tokenizer checkpoints
def test_stand_in_tokenizer_loads(tok, sdat_cfg):
    """The stand-in is a valid checkpoint, so the failures below come from what each test changes."""
    _, cfg, assets = load_tokenizer(tok)
    assert cfg == sdat_cfg and assets["norm_stats"]["norm_stats"]["state"]["mean"] == [0.0] * 8


def test_tokenizer_missing_folder(tmp_path, capsys):
    assert _encode(tmp_path / "nope", tmp_path) == 2
    assert f"{tmp_path / 'nope'}: no such checkpoint directory" in _one_error_line(capsys)
    assert not (tmp_path / "t.npz").exists()


def test_tokenizer_without_steps(tmp_path, capsys):
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)  # a workdir killed before its first save
    assert _encode(tmp_path / "empty", tmp_path) == 2
    assert f"{tmp_path / 'empty' / 'checkpoints'}: no checkpoint steps found" in _one_error_line(capsys)


def test_tokenizer_step_not_there(tok):
    with pytest.raises(CheckpointError, match=rf"{tok}: no step 7 \(available: \[0\]\)"):
        load_tokenizer(tok, step=7)


def test_policy_checkpoint_is_not_a_tokenizer(pol, tmp_path, capsys):
    """A policy workdir has `params` and an `sdat_config` asset too: it loaded as a tokenizer (the
    policy's weights as SDAT's) and failed later with a traceback."""
    assert _encode(pol, tmp_path) == 2
    line = _one_error_line(capsys)
    assert (
        f"{pol / 'checkpoints'}/1: a policy checkpoint, not a tokenizer checkpoint (its tokenizer: /runs/sdat)" in line
    )
    assert (
        main(
            [
                "train",
                "policy",
                "--config",
                "mint30m_dummy",
                "--workdir",
                str(tmp_path / "w"),
                "--tokenizer",
                str(pol),
                "--data-root",
                _root(),
            ]
        )
        == 2
    )
    assert "a policy checkpoint, not a tokenizer checkpoint" in _one_error_line(capsys)
    assert not (tmp_path / "w").exists()


def test_damaged_tokenizer(tok, tmp_path, capsys):
    bad = tmp_path / "sdat"
    shutil.copytree(tok, bad)
    shutil.rmtree(bad / "0" / "params")
    assert _encode(bad, tmp_path) == 2
    assert f"{bad}/0: cannot restore params/assets" in _one_error_line(capsys)


def test_tokenizer_config_of_another_version(sdat_cfg, tmp_path, capsys):
    class Newer:  # what a newer mint_jax would write: a field this version does not know
        def to_dict(self):
            return {**sdat_cfg.to_dict(), "new_knob": 3}

    d = tokenizer_checkpoint(tmp_path / "sdat", Newer())
    assert _encode(d, tmp_path) == 2
    line = _one_error_line(capsys)
    assert f"{d}/0/assets: unreadable sdat_config" in line and "new_knob" in line


def test_tokenizer_that_does_not_match_the_policy(sdat_cfg, tmp_path, capsys):
    other = dataclasses.replace(sdat_cfg, horizon=16, scales=(1, 2, 8))
    d = tokenizer_checkpoint(tmp_path / "sdat16", other)
    assert (
        main(
            [
                "train",
                "policy",
                "--config",
                "mint30m_dummy",
                "--workdir",
                str(tmp_path / "w"),
                "--tokenizer",
                str(d),
                "--data-root",
                _root(),
            ]
        )
        == 2
    )
    line = _one_error_line(capsys)
    assert f"tokenizer {d} does not match the policy config" in line
    assert "scales: policy (1, 2, 4) vs tokenizer (1, 2, 8)" in line and "horizon: data 8 vs tokenizer 16" in line
    assert not (tmp_path / "w").exists()


# ------------------------------------------------------------------ policy checkpoints
def _eval(checkpoint, tmp_path) -> int:
    return main(
        [
            "eval",
            "mjx",
            "--checkpoint",
            str(checkpoint),
            "--num-envs",
            "1",
            "--episodes-per-task",
            "1",
            "--task",
            "lift",
            "--out",
            str(tmp_path / "eval"),
            "--no-progress",
        ]
    )


def test_stand_in_policy_loads(pol, policy_cfg):
    p = Policy.load(pol)
    assert p.cfg == policy_cfg and p.n_action_steps == 4


def test_policy_missing_folder(tmp_path, capsys):
    assert _eval(tmp_path / "nope", tmp_path) == 2
    assert f"{tmp_path / 'nope'}: no such checkpoint directory" in _one_error_line(capsys)
    assert not (tmp_path / "eval").exists()


def test_policy_without_steps(tmp_path, capsys):
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    assert _eval(tmp_path / "run", tmp_path) == 2
    assert f"{tmp_path / 'run' / 'checkpoints'}: no checkpoint steps found" in _one_error_line(capsys)


def test_policy_step_not_there(pol):
    with pytest.raises(PolicyCheckpointError, match=r"checkpoints: no step 5 \(available: \[1\]\)"):
        load_policy(pol, step=5)


def test_tokenizer_checkpoint_is_not_a_policy(tok, tmp_path, capsys):
    assert _eval(tok, tmp_path) == 2
    line = _one_error_line(capsys)
    assert f"{tok}/0: cannot restore params/tokenizer/assets" in line and "is this a policy checkpoint?" in line


def test_policy_assets_without_policy_config(policy_cfg, sdat_cfg, tmp_path, capsys):
    wd = policy_checkpoint(tmp_path / "run", policy_cfg, sdat_cfg, state_dim=8, assets={"policy_config": DROP})
    assert _eval(wd, tmp_path) == 2
    assert f"{wd / 'checkpoints'}/1/assets: no 'policy_config' (not a policy checkpoint?)" in _one_error_line(capsys)


@pytest.mark.parametrize("where", ["top", "context"])
def test_policy_config_of_another_version(policy_cfg, sdat_cfg, tmp_path, capsys, where):
    d = policy_cfg.to_dict()
    (d if where == "top" else d["context"])["new_knob"] = 1  # in the context it was a TypeError traceback
    wd = policy_checkpoint(tmp_path / "run", policy_cfg, sdat_cfg, state_dim=8, assets={"policy_config": d})
    assert _eval(wd, tmp_path) == 2
    line = _one_error_line(capsys)
    assert f"{wd / 'checkpoints'}/1/assets: unreadable policy/SDAT config" in line and "new_knob" in line


def test_policy_whose_tokenizer_does_not_match(policy_cfg, sdat_cfg, tmp_path):
    wd = policy_checkpoint(tmp_path / "run", policy_cfg, dataclasses.replace(sdat_cfg, codebook_size=32), state_dim=8)
    with pytest.raises(MintError, match="codebook_size: policy 64 vs tokenizer 32"):
        Policy.load(wd)


# ------------------------------------------------------------------ --resume with a changed config
def test_policy_resume_with_a_changed_config(tok, tmp_path, capsys):
    """The run in WORKDIR was trained with depth 3 (its config.json, as `train` writes it); resuming it
    as `mint30m_dummy` (depth 2) is refused, naming the field, and the run is left as it was."""
    wd = tmp_path / "run"
    (wd / "checkpoints").mkdir(parents=True)
    cfg = policy_preset("mint30m_dummy", data_root=_root())
    old = cfg.replace(policy=cfg.policy.replace(depth=3), tokenizer=str(tok))
    config = json.dumps({**old.to_dict(), "resumed_from_step": None}, indent=2)
    (wd / "config.json").write_text(config)
    assert (
        main(
            [
                "train",
                "policy",
                "--config",
                "mint30m_dummy",
                "--workdir",
                str(wd),
                "--tokenizer",
                str(tok),
                "--data-root",
                _root(),
                "--resume",
                "--steps",
                "2",
                "--no-progress",
            ]
        )
        == 2
    )
    line = _one_error_line(capsys)
    assert f"--resume: the policy config differs from the run in {wd} in ['depth']" in line
    assert (wd / "config.json").read_text() == config and list((wd / "checkpoints").iterdir()) == []


def test_tokenizer_resume_with_a_changed_config(tmp_path, capsys):
    """The same for `mint train tokenizer`: the run's config.json has the other codebook mode."""
    wd = tmp_path / "run"
    (wd / "checkpoints").mkdir(parents=True)
    cfg = tokenizer_preset("sdat_dummy", data_root=_root())
    other = {"paper": "reference", "reference": "paper"}[cfg.sdat.codebook_mode]
    old = cfg.replace(sdat=dataclasses.replace(cfg.sdat, codebook_mode=other))
    config = json.dumps({**old.to_dict(), "resumed_from_step": None}, indent=2)
    (wd / "config.json").write_text(config)
    argv = ["train", "tokenizer", "--config", "sdat_dummy", "--workdir", str(wd), "--data-root", _root()]
    assert main([*argv, "--resume", "--steps", "2", "--no-progress"]) == 2
    line = _one_error_line(capsys)
    assert f"--resume: the tokenizer config differs from the run in {wd} in ['codebook_mode']" in line
    assert (wd / "config.json").read_text() == config and list((wd / "checkpoints").iterdir()) == []


# ------------------------------------------------------------------ norm_stats.json
GOOD = {"mean": [0.0, 0.0], "std": [1.0, 1.0], "q01": [-1.0, -1.0], "q99": [1.0, 1.0]}


@pytest.mark.parametrize(
    "content,needle",
    [
        (None, "norm stats file not found"),
        ("{not json", "unreadable norm stats"),
        ("[1, 2]", "no top-level 'norm_stats'"),
        ("5", "no top-level 'norm_stats'"),  # was a TypeError traceback
        (json.dumps({"stats": {}}), "key 'norm_stats': not an openpi norm_stats.json"),
        (json.dumps({"norm_stats": [GOOD]}), "key 'norm_stats/actions': norm stats lack an entry"),  # was TypeError
        (json.dumps({"norm_stats": {"actions": GOOD}}), "key 'norm_stats/state': norm stats lack an entry"),
        (json.dumps({"norm_stats": {"actions": GOOD, "state": [1.0]}}), "must be an object with mean/std/q01/q99"),
        (
            json.dumps({"norm_stats": {"actions": GOOD, "state": {**GOOD, "q99": None}}}),
            "fields must be vectors of one length",
        ),
        (
            json.dumps({"norm_stats": {"actions": GOOD, "state": {k: v for k, v in GOOD.items() if k != "q99"}}}),
            "key 'q99': norm stats entry lacks a field",
        ),
        (
            json.dumps({"norm_stats": {"actions": {**GOOD, "std": ["a", "b"]}, "state": GOOD}}),
            "key 'std': norm stats field is not a list of numbers",
        ),  # was a ValueError traceback
        (
            json.dumps({"norm_stats": {"actions": {**GOOD, "q01": [0.0]}, "state": GOOD}}),
            "fields must be vectors of one length",
        ),
    ],
)
def test_bad_norm_stats_files(tmp_path, content, needle):
    f = tmp_path / "norm_stats.json"
    if content is not None:
        f.write_text(content)
    with pytest.raises(DataError, match=needle) as e:
        NormStats.load(f)
    assert str(e.value).startswith(str(f))


@pytest.mark.parametrize(
    "content,needle",
    [
        (None, "norm stats file not found"),
        (json.dumps({"norm_stats": {"actions": {**GOOD, "std": ["a", "b"]}, "state": GOOD}}), "not a list of numbers"),
    ],
)
def test_bad_norm_stats_through_the_cli(tmp_path, capsys, content, needle):
    f = tmp_path / "stats.json"
    if content is not None:
        f.write_text(content)
    assert (
        main(
            [
                "train",
                "tokenizer",
                "--config",
                "sdat_dummy",
                "--workdir",
                str(tmp_path / "w"),
                "--data-root",
                _root(),
                "--norm-stats",
                str(f),
                "--steps",
                "1",
                "--no-progress",
            ]
        )
        == 2
    )
    line = _one_error_line(capsys)
    assert line.startswith(f"mint: error: {f}") and needle in line
    assert not (tmp_path / "w").exists()  # the run wrote nothing: no empty workdir left behind


def test_statistics_of_another_size_are_refused_by_the_loader():
    """Statistics given to the Loader (how both trainers pass them) with a 5-D state for LIBERO's 8-D one:
    a clear error naming the dataset, not a failure inside the tf.data graph."""
    root = rlds_path("libero_10_no_noops")

    def stats(d):
        return Stats(np.zeros(d), np.ones(d), -np.ones(d), np.ones(d))

    cfg = DataConfig(
        datasets=(DatasetSpec(str(root)),), horizon=4, batch_size=2, actions_only=True, repeat=False, shuffle=False
    )
    with pytest.raises(DataError, match=r"statistics have state/action sizes 5/7, but liber_o10 has 8/7") as e:
        Loader(cfg, process_index=0, process_count=1, norm_stats=[NormStats(stats(7), stats(5))])
    assert str(root) in str(e.value)
    ok = Loader(cfg, process_index=0, process_count=1, norm_stats=[NormStats(stats(7), stats(8))])
    assert next(iter(ok))["actions"].shape == (2, 4, 7)
