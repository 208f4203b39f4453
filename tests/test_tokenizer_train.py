"""`mint train tokenizer`: sdat_dummy trains on the LIBERO fixture through the CLI entry point.

One module-scoped run (the compile is paid once; the resumed run reuses the cached step) is shared
by the checks: the loss falls, the partial reconstructions improve with the scale, the checkpoint
loads as a tokenizer, --resume continues the step count and schedule, and the paper codebook mode
keeps the codebook equal to its EMA statistics (untouched by AdamW).
"""

import json

import jax
import numpy as np
import pytest

from mint_jax.cli import main
from mint_jax.configs.tokenizer import PRESETS, get_preset
from mint_jax.tokenizer.checkpoint import load_tokenizer
from tests.fixtures import fixtures_root, rlds_path

STEPS, RESUMED, LOG = 200, 210, 10


def _root() -> str:
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


def _train(workdir, *extra) -> int:
    return main(
        [
            "train",
            "tokenizer",
            "--config",
            "sdat_dummy",
            "--workdir",
            str(workdir),
            "--data-root",
            _root(),
            "--log-every",
            str(LOG),
            "--no-progress",
            *extra,
        ]
    )


def _records(workdir) -> list[dict]:
    return [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    wd = tmp_path_factory.mktemp("sdat") / "run"
    assert (
        _train(wd, "--steps", str(STEPS), "--checkpoint-every", "100", "--eval-chunks", "128", "--wandb", "offline")
        == 0
    )
    return wd


def test_workdir_layout(run):
    assert (run / "config.json").exists() and (run / "norm_stats.json").exists()
    assert json.loads((run / "config.json").read_text())["name"] == "sdat_dummy"
    assert sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == [100, STEPS]
    assert list((run / "tb").glob("events.out.tfevents.*"))
    run_id = (run / "wandb_run_id").read_text().strip()  # --wandb offline
    assert list((run / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
    for name in ("metrics.json", "reconstructions.png", "band_energy.png"):
        assert (run / "eval" / name).stat().st_size > 0


def test_loss_falls(run):
    recs = [r for r in _records(run) if r["step"] <= STEPS]
    assert [r["step"] for r in recs] == list(range(LOG, STEPS + 1, LOG))
    first = np.mean([r["total"] for r in recs[:2]])
    last = np.mean([r["total"] for r in recs[-2:]])
    assert np.isfinite(first) and last < 0.8 * first, (first, last)
    assert recs[-1]["chunks_per_s"] > 0


def test_checkpoint_loads_and_partials_improve_with_scale(run):
    from mint_jax.data import Loader
    from mint_jax.data.normalize import NormStats
    from mint_jax.tokenizer import metrics
    from mint_jax.train.tokenizer import tokenize_partials

    params, cfg, assets = load_tokenizer(run)
    preset = get_preset("sdat_dummy", data_root=_root())
    assert cfg == preset.sdat
    assert assets["source"]["preset"] == "sdat_dummy" and assets["source"]["step"] >= STEPS
    stats = NormStats.load(run / "norm_stats.json")
    assert assets["norm_stats"]["norm_stats"]["actions"] == stats.actions.to_json()
    # fixture chunks, normalised as in training (one unshuffled pass)
    dcfg = preset.data.replace(shuffle=False, repeat=False, batch_size=128)
    actions = next(iter(Loader(dcfg, process_index=0, process_count=1, norm_stats=[stats])))["actions"]
    assert actions.shape == (128, 8, 7)
    _, parts = tokenize_partials(cfg, params, actions)
    mse = metrics.scale_errors(cfg, parts, actions)["mse"]
    # x̂_1 clearly worst, x̂_K best; each finer scale no worse (measured here: 0.333, 0.275, 0.273)
    assert mse[-1] < 0.95 * mse[0], mse
    assert all(b <= a * 1.02 for a, b in zip(mse, mse[1:])), mse
    _, parts0 = tokenize_partials(cfg, _init_params(preset), actions)
    mse0 = metrics.scale_errors(cfg, parts0, actions)["mse"]
    assert mse[2] < 0.95 * mse0[2], (mse, mse0)  # and clearly better than the untrained tokenizer
    # the evaluation written after training saw the same chunks with the same (then latest) params
    written = json.loads((run / "eval" / "metrics.json").read_text())
    if assets["source"]["step"] == STEPS:
        np.testing.assert_allclose(written["reconstruction"]["mse"], mse, rtol=1e-5)


def _init_params(cfg):
    """The step-0 params of a run of `cfg` (the jitted init is cached from the training run)."""
    from mint_jax.train.tokenizer import init_train_state

    return init_train_state(cfg)["params"]


def test_resume_continues(run):
    from mint_jax.train.optim import learning_rate, model_ema_decay

    before = _records(run)
    assert _train(run, "--resume", "--steps", str(RESUMED), "--eval-chunks", "0") == 0
    new = _records(run)[len(before) :]
    assert [r["step"] for r in new] == [RESUMED]
    cfg = get_preset("sdat_dummy")
    # the step counter continued: the logged rate / EMA decay are the schedule's at steps STEPS..RESUMED-1
    steps = np.arange(STEPS, RESUMED)
    lr = np.mean([learning_rate(cfg.optim, s, RESUMED) for s in steps])
    decay = np.mean([model_ema_decay(cfg.optim, s) for s in steps])
    assert new[0]["lr"] == pytest.approx(float(lr), rel=1e-5)
    assert new[0]["model_ema"] == pytest.approx(float(decay), rel=1e-6)
    # and the weights were restored (a fresh init starts near the first logged loss)
    assert new[0]["total"] < 0.9 * before[0]["total"]
    _, _, assets = load_tokenizer(run)
    assert assets["source"]["step"] == RESUMED
    assert json.loads((run / "config.json").read_text())["resumed_from_step"] == STEPS


def test_existing_workdir_needs_a_flag(run, capsys):
    assert _train(run) == 2
    assert "--resume" in capsys.readouterr().err
    assert _train(run, "--resume", "--overwrite") == 2  # argparse's usage error, returned by main
    assert "not allowed with argument --resume" in capsys.readouterr().err


def test_resume_without_checkpoints(tmp_path, capsys):
    assert _train(tmp_path / "empty", "--resume") == 2
    assert "no checkpoints" in capsys.readouterr().err


def test_overwrite_refuses_foreign_folder(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("keep me")
    assert _train(tmp_path, "--overwrite") == 2
    assert "does not look like a training workdir" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").exists()


def test_unknown_preset(tmp_path, capsys):
    rc = main(["train", "tokenizer", "--config", "sdat_librro", "--workdir", str(tmp_path / "x")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "sdat_librro" in err and "sdat_libero" in err


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_valid(name):
    cfg = get_preset(name, data_root="/data")
    assert cfg.data.horizon == cfg.sdat.horizon and cfg.data.actions_only
    assert cfg.sdat.scales[-1] == cfg.sdat.latent_len
    if name.startswith(("sdat_sim", "sdat_metaworld")):  # CPU-sized recipes on generated demos (MJX, MetaWorld)
        assert cfg.recipe == "custom" and cfg.data.cameras == ()
        assert cfg.data.datasets[0].path.endswith(("mint_sim", "metaworld"))
    elif name != "sdat_dummy":
        assert cfg.data.batch_size == 1024 and cfg.recipe == "paper" and cfg.sdat.codebook_mode == "paper"
        assert (cfg.optim.lr, cfg.optim.weight_decay, cfg.optim.b2) == (3e-5, 0.01, 0.95)
        ref = get_preset(name, data_root="/data", recipe="reference")
        assert ref.sdat.codebook_mode == "reference" and ref.optim.lr == 3e-4 and ref.optim.grad_clip == 10
        from mint_jax.train.tokenizer import init_train_state

        shapes = init_train_state(cfg, abstract=True)["params"]  # the full-size model builds (no compute)
        assert shapes["quantizer"]["embedding"].shape == (cfg.sdat.codebook_size, cfg.sdat.code_dim)


def test_dataset_override():
    cfg = get_preset("sdat_libero").with_datasets(["/a/x", "/b/y"])
    assert [d.path for d in cfg.data.datasets] == ["/a/x", "/b/y"]
    assert all(d.norm_stats is None for d in cfg.data.datasets)


def _train_state(workdir, step):
    import orbax.checkpoint as ocp

    from mint_jax.files import checkpoint_manager as manager

    mgr = manager(workdir / "checkpoints", create=False, item_names=("train_state",))
    try:
        return mgr.restore(step, args=ocp.args.Composite(train_state=ocp.args.StandardRestore()))["train_state"]
    finally:
        mgr.close()


def _codebook_moments(opt_state, cfg) -> int:
    shape = (cfg.codebook_size, cfg.code_dim)
    return sum(np.shape(x) == shape for x in jax.tree_util.tree_leaves(opt_state))


def test_paper_codebook_is_its_ema(run):
    """sdat_dummy uses the paper's EMA codebook: the codebook equals its EMA statistics, with no
    Adam moments or weight decay on it, and the statistics were updated at every step."""
    cfg = get_preset("sdat_dummy")
    assert cfg.sdat.codebook_mode == "paper"
    ts = _train_state(run, STEPS)
    cb_state, params = ts["codebook_ema"], ts["params"]
    size = np.asarray(cb_state["cluster_size"], np.float64)
    # counts start at 1 per code and take (1 - g) of each step's B * sum(n_k) assignments
    g, v, q = cfg.sdat.ema_decay, cfg.sdat.codebook_size, cfg.data.batch_size * sum(cfg.sdat.scales)
    assert size.sum() == pytest.approx(g**STEPS * v + (1 - g**STEPS) * q, rel=1e-4)
    total = size.sum()
    smoothed = (size + cfg.sdat.ema_eps) / (total + v * cfg.sdat.ema_eps) * total
    expect = np.asarray(cb_state["embed_sum"]) / smoothed[:, None]
    np.testing.assert_allclose(np.asarray(params["quantizer"]["embedding"]), expect, rtol=1e-5, atol=1e-7)
    assert _codebook_moments(ts["opt_state"], cfg.sdat) == 0
    init = _init_params(cfg)["quantizer"]["embedding"]
    assert not np.allclose(np.asarray(params["quantizer"]["embedding"]), np.asarray(init), atol=1e-3)


@pytest.mark.parametrize("mode, moments", [("paper", 0), ("reference", 2)])
def test_codebook_optimizer_mask(mode, moments):
    """Adam moments for the codebook exist only when it is learned by gradient (no compile)."""
    import dataclasses

    from mint_jax.train.tokenizer import init_train_state

    cfg = get_preset("sdat_dummy")
    cfg = cfg.replace(sdat=dataclasses.replace(cfg.sdat, codebook_mode=mode))
    state = init_train_state(cfg, abstract=True)
    assert _codebook_moments(state["opt_state"], cfg.sdat) == moments
    assert ("codebook_ema" in state) == (mode == "paper")


@pytest.mark.slow
def test_reference_codebook_mode(tmp_path):
    """--codebook-mode reference: the codebook is trained by AdamW like every other weight."""
    wd = tmp_path / "ref"
    assert _train(wd, "--codebook-mode", "reference", "--steps", "3", "--eval-chunks", "0") == 0
    ts = _train_state(wd, 3)
    cfg = get_preset("sdat_dummy").sdat
    assert "codebook_ema" not in ts
    assert _codebook_moments(ts["opt_state"], cfg) == 2  # Adam mu and nu
    _, sdat, _ = load_tokenizer(wd)
    assert sdat.codebook_mode == "reference"
