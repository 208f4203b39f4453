"""Policy training on the LIBERO fixture: overfitting a small set, `mint train policy` with resume,
the inference API and intent injection on the trained checkpoint.

The frozen tokenizer is an untrained `sdat_dummy` SDAT (random init, statistics of the fixture):
token targets only need to be a deterministic function of the chunk, and the test checks they are
varied enough to be a real target.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.cli import main
from mint_jax.configs.policy import get_preset
from mint_jax.data.normalize import stats_from_asset
from mint_jax.policy.frozen_tokenizer import load_frozen_tokenizer
from tests.fixtures import fixtures_root, rlds_path, untrained_tokenizer


def _root() -> str:
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


@pytest.fixture(scope="module")
def tokenizer_dir(tmp_path_factory):
    return untrained_tokenizer(tmp_path_factory.mktemp("tok") / "sdat", _root())


def test_overfits_a_small_set(tokenizer_dir):
    """Token accuracy -> ~1 on 16 fixed frames (teacher forced), and greedy scale-by-scale decoding
    then reproduces the tokens and the tokenizer's own reconstruction."""
    from mint_jax.policy.observation import observation_from_batch
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train import policy as tp
    from mint_jax.train.common import struct_of

    cfg = get_preset("mint30m_dummy", data_root=_root())
    tok, scfg, assets = load_frozen_tokenizer(tokenizer_dir, cfg.policy, cfg.data.horizon)
    cfg = cfg.replace(data=cfg.data.replace(shuffle=True, seed=3))
    batch = tp.held_batch(cfg, stats_from_asset(assets["norm_stats"]), 16)
    obs = jax.tree.map(jnp.asarray, observation_from_batch(cfg.policy, batch))
    actions = jnp.asarray(batch["actions"])
    targets, _ = tp.token_targets(SDAT(scfg), tok, actions)
    assert len(np.unique(np.asarray(targets))) >= 6, "degenerate token targets"

    state = tp.init_train_state(cfg)
    step = tp.make_train_step(cfg.policy, scfg, cfg.optim, struct_of(state["params"]), False)
    hist = []
    for _ in range(150):
        state, m = step(state, tok, obs, actions, np.int32(150))
        hist.append(float(m["acc_all"]))
    assert np.mean(hist[:5]) < 0.5
    assert np.mean(hist[-5:]) > 0.97, hist[-10:]
    ev, pred = tp.make_eval_fn(cfg.policy, scfg)(state["params"], tok, obs, actions)
    assert float(ev["eval_acc_all"]) > 0.9, ev
    assert float(ev["eval_action_mse"]) < float(ev["eval_tokenizer_mse"]) + 0.05, ev
    assert pred.shape == (16, 8, 7)


def _train(workdir, tokenizer, *extra) -> int:
    return main(
        [
            "train",
            "policy",
            "--config",
            "mint30m_dummy",
            "--workdir",
            str(workdir),
            "--tokenizer",
            str(tokenizer),
            "--data-root",
            _root(),
            "--batch-size",
            "4",
            "--log-every",
            "1",
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def run(tmp_path_factory, tokenizer_dir):
    wd = tmp_path_factory.mktemp("policy") / "run"
    assert _train(wd, tokenizer_dir, "--steps", "2") == 0
    assert _train(wd, tokenizer_dir, "--steps", "4", "--resume") == 0
    return wd


def test_cli_run_and_resume(run):
    assert sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == [2, 4]
    recs = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [1, 2, 3, 4]
    assert all(np.isfinite(r["total"]) and 0 <= r["acc_all"] <= 1 for r in recs)
    assert {"acc_s1", "acc_s2", "acc_s3", "grad_norm", "lr"} <= set(recs[0])
    ev = json.loads((run / "eval" / "metrics.json").read_text())
    assert {"eval_acc_s1", "eval_action_mse", "eval_gripper_acc"} <= set(ev)
    assert (run / "eval" / "actions.png").stat().st_size > 0
    assert json.loads((run / "config.json").read_text())["resumed_from_step"] == 2


def test_inference_api(run):
    from mint_jax.policy.api import Policy

    p = Policy.load(run)
    rng = np.random.default_rng(0)
    img = lambda: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)  # noqa: E731
    obs = {
        "images": {"primary": img(), "wrist": img()},
        "state": rng.normal(size=8).astype(np.float32),
        "prompt": "put the bowl on the plate",
    }
    acts = [p.infer(obs) for _ in range(6)]
    assert all(a.shape == (7,) and np.isfinite(a).all() for a in acts)
    assert {float(a[6]) for a in acts} <= {0.0, 1.0}  # gripper re-binarised, dataset units
    assert p._ens.now == 8  # two chunks of n_action_steps = 4 were generated
    chunk = p.infer_chunk(obs)
    assert chunk.shape == (4, 7)
    with pytest.raises(Exception, match="camera 'wrist'"):
        p.infer_chunk({**obs, "images": {"primary": img()}})


def test_intent_injection(run):
    from mint_jax.policy.api import Policy
    from mint_jax.policy.injection import IntentInjector

    p = Policy.load(run)
    rng = np.random.default_rng(1)
    demo = np.concatenate([rng.normal(scale=0.3, size=(20, 6)), (np.arange(20) > 9)[:, None]], 1).astype(np.float32)
    inj = IntentInjector.from_demo(p, demo, strategy="time")
    assert inj.tokens[0].shape == (20, 1)
    obs = {
        "images": {
            "primary": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
            "wrist": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
        },
        "state": rng.normal(size=8).astype(np.float32),
        "prompt": "open the drawer",
    }
    m = p.observation(obs)
    free = p.sample(m, rng=jax.random.PRNGKey(0))
    for t in (0, 12, 99):
        forced = inj.forced(t)
        assert np.array_equal(forced[0], inj.tokens[0][min(t, 19) : min(t, 19) + 1])
        out = p.sample(m, forced=forced, rng=jax.random.PRNGKey(0))
        assert np.array_equal(out["idx"][0], forced[0])
    other = (free["idx"][0] + 1) % p.cfg.codebook_size
    out = p.sample(m, forced=[other], rng=jax.random.PRNGKey(0))
    assert np.abs(out["actions"] - free["actions"]).max() > 1e-4
    # nearest-neighbour strategies pick the demo step closest to the live observation
    states = rng.normal(size=(20, 8)).astype(np.float32)
    inj_s = IntentInjector.from_demo(p, demo, strategy="state", demo_states=states)
    assert inj_s.index(0, {**obs, "state": states[7]}) == 7
    demo_obs = [{**obs, "state": s} for s in states]
    inj_e = IntentInjector.from_demo(p, demo, strategy="embedding", demo_observations=demo_obs)
    assert inj_e.index(0, demo_obs[13]) == 13


def test_bad_tokenizer_and_flags(tmp_path, tokenizer_dir, capsys):
    import dataclasses

    from mint_jax.tokenizer.checkpoint import load_tokenizer, save_tokenizer

    params, scfg, assets = load_tokenizer(tokenizer_dir)
    other = dataclasses.replace(scfg, codebook_size=32)
    params = {**params, "quantizer": {**params["quantizer"], "embedding": params["quantizer"]["embedding"][:32]}}
    save_tokenizer(tmp_path / "tok32", params, other, norm_stats=assets["norm_stats"])
    assert _train(tmp_path / "w", tmp_path / "tok32", "--steps", "1") == 2
    assert "codebook_size: policy 64 vs tokenizer 32" in capsys.readouterr().err
    assert not (tmp_path / "w").exists()
    assert main(["train", "policy", "--config", "nope", "--workdir", str(tmp_path / "x")]) == 2
    assert "unknown policy preset 'nope'" in capsys.readouterr().err


def test_mint4b_dummy_cli_from_openpi(tmp_path, tokenizer_dir):
    """`mint train policy --config mint4b_dummy --init-from-openpi ... --freeze vision`: trains, the frozen
    SigLIP stays bit-identical to the π0.5 checkpoint, and the inference API loads the result."""
    from mint_jax.cli import main
    from mint_jax.interop.openpi import load_params
    from mint_jax.policy.api import Policy
    from tests.fixtures import fixture_path

    pi05 = fixture_path("openpi_pi05_tiny", "pi05_tiny_base")
    wd = tmp_path / "m4b"
    assert (
        main(
            [
                "train",
                "policy",
                "--config",
                "mint4b_dummy",
                "--workdir",
                str(wd),
                "--tokenizer",
                str(tokenizer_dir),
                "--data-root",
                _root(),
                "--steps",
                "3",
                "--log-every",
                "1",
                "--no-progress",
                "--init-from-openpi",
                str(pi05),
                "--freeze",
                "vision",
            ]
        )
        == 0
    )
    recs = [json.loads(x) for x in (wd / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in recs] == [1, 2, 3] and all(np.isfinite(r["total"]) for r in recs)
    p = Policy.load(wd)
    src = load_params(pi05, subtree=("PaliGemma", "img"), dtype=None)
    got = p.params["policy"]["PaliGemma"]["img"]
    np.testing.assert_array_equal(np.asarray(got["embedding"]["kernel"]), src["embedding"]["kernel"])
    rng = np.random.default_rng(0)
    img = lambda: rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)  # noqa: E731
    a = p.infer(
        {
            "images": {"primary": img(), "wrist": img()},
            "state": rng.normal(size=8).astype(np.float32),
            "prompt": "put the bowl on the plate",
        }
    )
    assert a.shape == (7,) and np.isfinite(a).all()
