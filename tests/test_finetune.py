"""Fine-tuning from a MINT policy checkpoint (`mint train policy --init-from CKPT[@STEP]`), in the dummy form of
the Bridge -> LIBERO recipe: `mint30m_dummy` pretrained on the BridgeV2 fixture, then fine-tuned on the LIBERO
fixture from that checkpoint. Checked: the fine-tuning run starts from the pretrained EMA parameters leaf for
leaf with a fresh optimizer state, keeps the pretrained run's frozen tokenizer, and owns LIBERO's statistics
(saved in its checkpoint and used by inference), not Bridge's; `@STEP` picks a step; another architecture is
refused with every differing leaf named.

The tokenizer is an untrained `sdat_dummy` (random init; its statistics, the LIBERO fixture's, are not used:
each policy run computes its own over its data)."""

import json

import jax
import numpy as np
import pytest

from mint_jax.cli import main
from mint_jax.data import open_dataset
from mint_jax.data.config import DatasetSpec
from mint_jax.data.stats import compute_norm_stats
from mint_jax.errors import ConfigError
from tests.fixtures import fixtures_root, rlds_path, untrained_tokenizer


def _rlds(name: str) -> str:
    return str(rlds_path(name))


def _train(workdir, *extra) -> int:
    args = ["train", "policy", "--config", "mint30m_dummy", "--workdir", str(workdir), "--batch-size", "4"]
    return main([*args, "--log-every", "1", "--no-progress", *extra])


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory):
    """`mint30m_dummy` on the Bridge fixture, 3 steps, checkpoints at 2 and 3."""
    tmp = tmp_path_factory.mktemp("ft")
    tok = untrained_tokenizer(tmp / "sdat", str(fixtures_root() / "rlds"))
    wd = tmp / "bridge"
    extra = ("--dataset", _rlds("bridge_dataset"), "--tokenizer", str(tok), "--steps", "3", "--checkpoint-every", "2")
    extra += ("--set", "eval_batch=0")  # no final evaluation: not what is tested here
    assert _train(wd, *extra) == 0
    return wd


@pytest.fixture(scope="module")
def finetuned(pretrained):
    wd = pretrained.parent / "libero"
    extra = ("--dataset", _rlds("libero_10_no_noops"), "--init-from", str(pretrained), "--set", "eval_batch=0")
    assert _train(wd, *extra, "--steps", "2") == 0
    return wd


def _stats(path) -> dict:
    return json.loads((path / "norm_stats.json").read_text())["norm_stats"]


def test_the_finetuned_run_owns_liberos_statistics(pretrained, finetuned):
    """Bridge's statistics in the pretrained run, LIBERO's (computed over the LIBERO fixture) in the fine-tuned
    one: in its norm_stats.json, its checkpoint's assets and the Policy loaded from it."""
    from mint_jax.policy.api import Policy, load_policy

    libero = compute_norm_stats([open_dataset(DatasetSpec(_rlds("libero_10_no_noops")))], progress=False)
    bridge = compute_norm_stats([open_dataset(DatasetSpec(_rlds("bridge_dataset")))], progress=False)
    ft, pre = _stats(finetuned), _stats(pretrained)
    np.testing.assert_allclose(ft["actions"]["q99"], libero.actions.q99, rtol=1e-6)
    np.testing.assert_allclose(ft["state"]["mean"], libero.state.mean, rtol=1e-6)
    np.testing.assert_allclose(pre["actions"]["q99"], bridge.actions.q99, rtol=1e-6)
    assert not np.allclose(ft["actions"]["q99"], pre["actions"]["q99"])
    assert len(ft["state"]["mean"]) == 8 and len(pre["state"]["mean"]) == 7  # LIBERO's 8-D state, Bridge's 7-D
    *_, assets = load_policy(finetuned, params=False)
    assert assets["norm_stats"]["norm_stats"] == ft
    assert assets["source"]["config"]["init_from"] == str(pretrained)
    policy = Policy.load(finetuned)
    np.testing.assert_allclose(policy.normalizer.stats.actions.q01, libero.actions.q01, rtol=1e-6)


def test_the_finetuned_run_keeps_the_pretrained_tokenizer(pretrained, finetuned):
    from mint_jax.policy.api import load_policy

    _, tok_pre, *_ = load_policy(pretrained, params=False)
    _, tok_ft, _, _, assets = load_policy(finetuned, params=False)
    for a, b in zip(jax.tree.leaves(tok_pre), jax.tree.leaves(tok_ft), strict=True):
        np.testing.assert_array_equal(a, b)
    assert json.loads((finetuned / "config.json").read_text())["tokenizer"] is None
    assert assets["source"]["tokenizer"] == f"the tokenizer of --init-from {pretrained}"


def _finetune_config(init_from, **policy):
    from mint_jax.configs.policy import get_preset

    cfg = get_preset("mint30m_dummy").with_datasets([_rlds("libero_10_no_noops")])
    return cfg.replace(init_from=str(init_from), policy=cfg.policy.replace(**policy))


def test_step_0_is_the_pretrained_ema_params_with_a_fresh_optimizer(pretrained):
    """The fine-tuning state before its first step: every leaf the pretrained checkpoint's (EMA params, the ones
    inference uses), at the latest step or the one after '@'; step 0 and zero Adam moments."""
    from mint_jax.policy.api import load_policy
    from mint_jax.train.policy import init_train_state

    for spec, step in ((str(pretrained), 3), (f"{pretrained}@2", 2)):
        state = init_train_state(_finetune_config(spec))
        want, *_ = load_policy(pretrained, step)
        got_flat, want_flat = jax.tree_util.tree_flatten_with_path(state["params"])[0], jax.tree.leaves(want)
        assert len(got_flat) == len(want_flat) > 10
        for (path, a), b in zip(got_flat, want_flat, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=jax.tree_util.keystr(path))
        assert int(state["step"]) == 0
        moments = [x for x in jax.tree.leaves(state["opt_state"]) if np.ndim(x) > 0]
        assert moments and all(not np.any(np.asarray(m)) for m in moments)
    other, *_ = load_policy(pretrained, 2)
    latest, *_ = load_policy(pretrained, 3)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(other), jax.tree.leaves(latest)))


def test_another_architecture_names_every_leaf_that_differs(pretrained):
    from mint_jax.train.policy import init_train_state

    with pytest.raises(ConfigError) as e:
        init_train_state(_finetune_config(pretrained, mlp_dim=96))
    msg = str(e.value)
    assert f"--init-from {pretrained}" in msg and "leaves differ" in msg
    assert "(2 leaves differ" in msg  # the MLP kernels of the stacked layers, named with both shapes
    assert "mlp/gating_einsum: checkpoint (2, 2, 64, 128) vs model (2, 2, 64, 96)" in msg
    assert "mlp/linear: checkpoint (2, 128, 64) vs model (2, 96, 64)" in msg
    with pytest.raises(Exception, match="no step 7"):
        init_train_state(_finetune_config(f"{pretrained}@7"))


def test_init_from_and_openpi_are_exclusive(pretrained):
    with pytest.raises(ConfigError, match="a run starts from one checkpoint"):
        _finetune_config(pretrained).replace(init_from_openpi="/x")
