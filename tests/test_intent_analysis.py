"""The s1 analysis (`tokenizer/intent_analysis.py`, `mint tokenizer analyze`): the NMI against an independent
computation (scipy's entropies: I = H(a) + H(b) - H(a, b)), and the chunks' phase labels, tasks and units read back
from demonstrations written by the project's writer with known phases."""

import json

import jax
import numpy as np
import pytest
from scipy.stats import entropy

from mint_jax.configs.tokenizer import get_preset
from mint_jax.errors import DataError
from mint_jax.tokenizer import intent_analysis as ia
from mint_jax.tokenizer.api import Tokenizer
from mint_jax.tokenizer.model import SDAT

T, PHASE_LEN = 20, 5


def _nmi_reference(a, b) -> float:
    pairs = np.stack([a, b], 1)
    _, joint = np.unique(pairs, axis=0, return_counts=True)
    ha, hb = entropy(np.unique(a, return_counts=True)[1]), entropy(np.unique(b, return_counts=True)[1])
    return (ha + hb - entropy(joint)) / ((ha + hb) / 2)


def test_nmi_matches_entropies_and_known_cases():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 7, 600)
    b = (3 * a + rng.integers(0, 3, 600)) % 5  # dependent on a, not a function of it
    assert ia.normalized_mutual_information(a, b) == pytest.approx(_nmi_reference(a, b), abs=1e-12)
    assert 0.05 < ia.normalized_mutual_information(a, b) < 0.95
    assert ia.normalized_mutual_information(a, (a + 3) * 10) == pytest.approx(1.0)  # a relabelling
    assert ia.normalized_mutual_information([0, 0, 1, 1], [0, 1, 0, 1]) == pytest.approx(0.0, abs=1e-12)
    assert ia.normalized_mutual_information([4, 4, 4], [1, 1, 1]) == 1.0
    with pytest.raises(ValueError, match="one length"):
        ia.normalized_mutual_information([0, 1], [0, 1, 2])


def _demos(path, with_phase=True):
    from mint_jax.sim.demos import Episode, write_demos

    rng = np.random.default_rng(1)
    eps = []
    for i in range(6):
        task = ("lift", "push")[i % 2]
        act = np.zeros((T, 7), np.float32)
        act[:, :3] = rng.normal(0, 0.01, (T, 3))
        act[:, 6] = (np.arange(T) < 10).astype(np.float32)
        phase = np.arange(T) // PHASE_LEN + (4 if task == "push" else 0)
        eps.append(Episode(task, f"{task} the red cube", rng.normal(0, 1, (T, 16)).astype(np.float32), act,
                           phase.astype(np.int32), np.zeros((T, 9)), np.zeros((T, 3))))  # fmt: skip
    out = write_demos(eps, path, num_shards=2, progress=False)
    return out, eps


def _tokenizer():
    cfg = get_preset("sdat_sim_dummy").sdat
    params = SDAT(cfg).init(jax.random.PRNGKey(0), np.zeros((2, cfg.horizon, cfg.action_dim), np.float32))["params"]
    return Tokenizer(params, cfg, assets={})  # no statistics: chunks in dataset units


def test_chunks_carry_their_first_steps_phase_task_and_actions(tmp_path):
    d, eps = _demos(tmp_path / "demos")
    tok = _tokenizer()
    data = ia.chunks_with_phases(tok, str(d))
    assert len(data["phase"]) == 6 * T  # one chunk per step
    assert data["tasks"] == ["lift the red cube", "push the red cube"]
    push = data["task"] == data["tasks"].index("push the red cube")
    np.testing.assert_array_equal(data["phase"], data["step"] // PHASE_LEN + np.where(push, 4, 0))
    firsts = {tuple(np.round(e.action[0, :3], 6)) for e in eps}
    at0 = data["actions"][data["step"] == 0][:, 0, :3]
    assert {tuple(np.round(a, 6)) for a in at0} == firsts  # the chunk from step 0 starts with the episode's a[0]
    res = ia.analyze(tok, str(d), max_chunks=50)
    assert res["chunks"] == 50 and len(res["_pc"]) == 50
    assert res["nmi"]["phase"] == pytest.approx(ia.normalized_mutual_information(res["_s1"], res["_phase"]))
    assert set(res["chance"]) == {"phase", "task", "task_phase"}


def test_the_command_writes_json_and_plot_and_refuses_data_without_phases(tmp_path):
    from mint_jax.cli import main
    from mint_jax.tokenizer.checkpoint import save_tokenizer

    d, _ = _demos(tmp_path / "demos")
    tok = _tokenizer()
    ckpt = save_tokenizer(tmp_path / "sdat", tok.params, tok.cfg)
    args = ["tokenizer", "analyze", "--checkpoint", str(ckpt), "--dataset", str(d), "--out", str(tmp_path / "a")]
    assert main(args) == 0
    summary = json.loads((tmp_path / "a" / "s1_analysis.json").read_text())
    assert summary["chunks"] == 6 * T and 0.0 <= summary["nmi"]["phase"] <= 1.0
    assert (tmp_path / "a" / "s1_latents.png").stat().st_size > 10_000
    with pytest.raises(DataError, match="steps/phase"):
        ia._phases(str(_no_phase_dataset(tmp_path / "plain")))


def _no_phase_dataset(path):
    from mint_jax.data.writer import episode_features, write_rlds

    t = 12
    ep = {
        "steps": {
            "observation": {"state": np.zeros((t, 16), np.float32)},
            "action": np.zeros((t, 7), np.float32),
            "language_instruction": ["lift"] * t,
            "reward": np.zeros(t, np.float32),
            "discount": np.ones(t, np.float32),
            "is_first": np.arange(t) == 0,
            "is_last": np.arange(t) == t - 1,
            "is_terminal": np.arange(t) == t - 1,
        },
        "episode_metadata": {"file_path": "plain/0"},
    }
    return write_rlds(path, "plain", episode_features(state_dim=16, cameras=()), {"train": [ep]}, num_shards=1)
