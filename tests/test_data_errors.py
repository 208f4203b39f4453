"""Bad input: every case gets a clear error naming the file (and key / episode), a non-zero exit from
the CLI without a traceback, and nothing half-written at the output path."""

import contextlib
import io
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mint_jax.data import DataConfig, DatasetSpec, Loader, open_dataset
from mint_jax.data.writer import episode_features, write_rlds
from mint_jax.errors import ConfigError, DataError
from tests.fixtures import REPO_ROOT, rlds_path


def _episode(t, *, action_dim=7, state_dim=8, nan_at=None, inf_at=None, cams=("image", "wrist_image")):
    rng = np.random.default_rng(t)
    a = rng.normal(size=(t, action_dim)).astype(np.float32)
    a[:, -1] = np.where(np.arange(t) < t // 2, -1.0, 1.0)
    if nan_at is not None:
        a[nan_at, 1] = np.nan
    if inf_at is not None:
        a[inf_at, 0] = np.inf
    obs = {c: np.full((t, 16, 16, 3), 90, np.uint8) for c in cams}
    obs["state"] = rng.normal(size=(t, state_dim)).astype(np.float32)
    last = np.arange(t) == t - 1
    return {
        "steps": {
            "observation": obs,
            "action": a,
            "language_instruction": ["pick it"] * t,
            "reward": last.astype(np.float32),
            "discount": np.ones(t, np.float32),
            "is_first": np.arange(t) == 0,
            "is_last": last,
            "is_terminal": last,
        },
        "episode_metadata": {"file_path": "/gen/demo.hdf5"},
    }


def _write(tmp_path, name, episodes, **feat):
    cams = feat.pop("cams", ("image", "wrist_image"))
    features = episode_features(image_shape=(16, 16, 3), cameras=cams, **feat)
    return write_rlds(tmp_path / name, name, features, {"train": episodes}, num_shards=2)


def _cli(*args, cwd, subprocess_run=False):
    """`mint ARGS`: in this process by default (`mint_jax.cli.main`, the function the console script runs; its
    return value is the exit status), or as a real `python -m mint_jax.cli` process (each costs ~15 CPU-s of
    imports), which one test per error path keeps."""
    if subprocess_run:
        return subprocess.run(
            [sys.executable, "-m", "mint_jax.cli", *map(str, args)],
            cwd=cwd,
            capture_output=True,
            text=True,
            env={"PYTHONPATH": str(REPO_ROOT), "PATH": "/usr/bin:/bin"},
        )
    from mint_jax.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in args])
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def _assert_clean_failure(res, *needles, out=None):
    assert res.returncode == 2, res.stdout + res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    err = [line for line in res.stderr.splitlines() if line.startswith("mint: error:")]
    assert len(err) == 1, res.stderr
    for n in needles:
        assert str(n) in err[0], (n, err[0])
    if out is not None:
        assert not out.exists(), "output written despite the error"
        assert not list(out.parent.glob(f".{out.name}*")), "temporary file left behind"


def _stats(tmp_path, dataset, *extra, subprocess_run=False):
    out = tmp_path / "out" / "norm_stats.json"
    return _cli(
        "data", "stats", "--dataset", dataset, "--out", out, *extra, cwd=tmp_path, subprocess_run=subprocess_run
    ), out


@pytest.fixture
def libero_copy(tmp_path):
    dst = tmp_path / "libero_10_no_noops"
    shutil.copytree(rlds_path("libero_10_no_noops"), dst)
    for f in dst.rglob("*"):
        f.chmod(0o644 if f.is_file() else 0o755)
    return dst


def _shard(root, i):
    return sorted((root / "1.0.0").glob("*.tfrecord-*"))[i]


def test_truncated_tfrecord(tmp_path, libero_copy):
    shard = _shard(libero_copy, 1)
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) * 3 // 5])
    with pytest.raises(DataError, match="corrupt or truncated TFRecord") as e:
        list(
            Loader(
                DataConfig(
                    datasets=(DatasetSpec(str(libero_copy)),),
                    actions_only=True,
                    normalization="none",
                    repeat=False,
                    short_episodes="pad",
                ),
                process_index=0,
                process_count=1,
            )
        )
    assert shard.name in str(e.value)
    res, out = _stats(tmp_path, libero_copy)
    _assert_clean_failure(res, shard.name, "truncated", out=out)


def test_corrupt_tfrecord(tmp_path, libero_copy):
    shard = _shard(libero_copy, 0)
    data = bytearray(shard.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # breaks the record's CRC
    shard.write_bytes(bytes(data))
    res, out = _stats(tmp_path, libero_copy, subprocess_run=True)  # the real process: exit 2, no traceback
    _assert_clean_failure(res, shard.name, "corrupt", out=out)
    res = _cli("data", "inspect", "--dataset", libero_copy, "--json", cwd=tmp_path)
    _assert_clean_failure(res, shard.name)


def test_missing_shard_file(tmp_path, libero_copy):
    shard = _shard(libero_copy, 1)
    shard.unlink()
    res, out = _stats(tmp_path, libero_copy)
    _assert_clean_failure(res, shard.name, "missing", out=out)


def test_missing_feature_key(tmp_path):
    # A LIBERO-looking dataset without a state: the libero layout names the missing key.
    root = _write(tmp_path, "nostate", [_episode(20)], state_dim=8)
    with pytest.raises(DataError, match="steps/observation/joint_state"):
        open_dataset(
            DatasetSpec(str(root), layout="generic", keys={"action": "action", "state": "observation/joint_state"})
        )
    res, out = _stats(tmp_path, root, "--layout", "generic", "--keys", "action=action", "state=observation/proprio")
    _assert_clean_failure(res, "features.json", "steps/observation/proprio", out=out)


def test_wrong_action_dimension(tmp_path):
    root = _write(tmp_path, "act6", [_episode(20, action_dim=6)], action_dim=6)
    res, out = _stats(tmp_path, root)
    _assert_clean_failure(res, "features.json", "steps/action", "(6,)", out=out)


@pytest.mark.parametrize("bad", [{"nan_at": 7}, {"inf_at": 0}])
def test_non_finite_actions(tmp_path, bad):
    root = _write(tmp_path, "nan", [_episode(20), _episode(24), _episode(22, **bad)])
    res, out = _stats(tmp_path, root)
    # Episode 3 of 3 lands in the second shard as its record 1.
    _assert_clean_failure(res, "nan-train.tfrecord-00001-of-00002", "episode", "__1", "non-finite", out=out)


def test_episode_shorter_than_horizon(tmp_path):
    root = _write(tmp_path, "short", [_episode(20), _episode(5), _episode(20)])
    cfg = DataConfig(
        datasets=(DatasetSpec(str(root)),),
        horizon=16,
        actions_only=True,
        normalization="none",
        repeat=False,
        shuffle=False,
    )
    with pytest.raises(DataError) as e:
        list(Loader(cfg, process_index=0, process_count=1))
    msg = str(e.value)
    # 3 episodes over 2 shards: [ep0], [ep1, ep2] -> the short one is record 0 of shard 1.
    assert "short-train.tfrecord-00001-of-00002__0" in msg
    assert "5 steps" in msg and "H=16" in msg and "short_episodes='drop'" in msg
    # The documented escape hatches work on the same data.
    n_drop = sum(len(b["step"]) for b in Loader(cfg.replace(short_episodes="drop"), process_index=0, process_count=1))
    n_pad = sum(len(b["step"]) for b in Loader(cfg.replace(short_episodes="pad"), process_index=0, process_count=1))
    assert (n_drop, n_pad) == (40, 45)


def test_empty_dataset(tmp_path):
    root = _write(tmp_path, "empty", [])
    res, out = _stats(tmp_path, root)
    _assert_clean_failure(res, "empty dataset", str(root), out=out)


def test_unknown_layout(tmp_path):
    root = _write(tmp_path, "odd", [_episode(20, state_dim=5, cams=("rgb",))], state_dim=5, cams=("rgb",))
    res, out = _stats(tmp_path, root)
    _assert_clean_failure(res, "unknown layout", "features.json", "--layout generic", out=out)
    not_rlds = tmp_path / "not_rlds"
    not_rlds.mkdir()
    (not_rlds / "notes.txt").write_text("hello")
    res, out = _stats(tmp_path, not_rlds)
    _assert_clean_failure(res, "unknown layout", "dataset_info.json", out=out)
    res, out = _stats(tmp_path, tmp_path / "does_not_exist")
    _assert_clean_failure(res, "no such dataset directory", out=out)


def test_unknown_layout_name_and_config_errors():
    with pytest.raises(ConfigError, match="unknown layout 'droid'"):
        open_dataset(DatasetSpec(str(rlds_path("bridge_dataset")), layout="droid"))
    with pytest.raises(ConfigError, match="normalization"):
        DataConfig(datasets=(DatasetSpec("x"),), normalization="minmax")


def test_good_stats_written_atomically(tmp_path):
    res, out = _stats(tmp_path, rlds_path("libero_spatial_no_noops"))
    assert res.returncode == 0, res.stderr
    assert out.exists() and not list(out.parent.glob(".norm_stats.json*"))
