"""`Normalizer` (`data/normalize.py`): one object for a checkpoint's statistics, mode and clip flag, used by
`Policy`, the MJX evaluator (its jnp path, inside jit) and a server. It must equal what `Policy` computed
before it existed (the reference functions below are those methods, verbatim but for `self`), on random
data, on both xp paths, and name both sizes when the state does not fit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.data.normalize import MODES, Normalizer, normalize, stats_from_asset, unnormalize
from mint_jax.data.standardize import GRIPPER_DIMS
from mint_jax.errors import DataError
from mint_jax.policy.api import Policy
from mint_jax.policy.observation import ObservationError
from mint_jax.tokenizer.config import SDATConfig
from tests.tiny import sim_policy_config

STATE_DIM = 9


def _asset(mode="quantile", clip=True, seed=0) -> dict:
    """A checkpoint's `norm_stats` asset (`train/norm_stats.py: norm_stats_asset`) with random statistics."""
    rng = np.random.default_rng(seed)

    def stats(d):
        q01 = rng.normal(size=d)
        return {
            "mean": rng.normal(size=d).tolist(),
            "std": rng.uniform(0.1, 2, d).tolist(),
            "q01": q01.tolist(),
            "q99": (q01 + rng.uniform(0.2, 3, d)).tolist(),
        }

    return {
        "normalization": mode,
        "clip_normalized": clip,
        "norm_stats": {"actions": stats(7), "state": stats(STATE_DIM)},
        "metadata": {"seed": seed},
    }


def _data(shape, seed=1):
    x = (np.random.default_rng(seed).normal(size=shape) * 3).astype(np.float32)
    if shape[-1] == 7:
        x[..., 6] = np.random.default_rng(seed + 1).integers(0, 2, size=shape[:-1])  # binary gripper
    return x


# the three `Policy` methods as they were (mode from `_norm`, stats from `stats_from_asset`)
def _ref_state(norm, state):
    st = stats_from_asset(norm)
    if st is None or state is None:
        return state
    mode = norm["normalization"] if norm else "none"
    return normalize(np.asarray(state, np.float32), st.state, mode, clip=norm.get("clip_normalized", True))


def _ref_unnorm_actions(norm, actions):
    st = stats_from_asset(norm)
    if st is None:
        return np.asarray(actions)
    return unnormalize(np.asarray(actions, np.float32), st.actions, norm["normalization"], binary_dims=GRIPPER_DIMS)


def _ref_norm_actions(norm, actions):
    st = stats_from_asset(norm)
    if st is None:
        return np.asarray(actions, np.float32)
    return normalize(
        np.asarray(actions, np.float32),
        st.actions,
        norm["normalization"],
        binary_dims=GRIPPER_DIMS,
        clip=norm.get("clip_normalized", True),
    )


CASES = [(m, c) for m in MODES for c in (True, False)]


@pytest.mark.parametrize("mode,clip", CASES)
def test_numpy_path_equals_the_policy_methods_it_replaced(mode, clip):
    norm = _asset(mode, clip)
    nz = Normalizer.from_asset(norm)
    assert (nz.mode, nz.clip, nz.action_binary_dims, nz.state_dim) == (mode, clip, GRIPPER_DIMS, STATE_DIM)
    s, a = _data((5, 3, STATE_DIM)), _data((5, 16, 7), seed=3)
    a64 = a.astype(np.float64)  # float64 input: converted to float32 first, as before
    for got, want in (
        (nz.normalize_state(s), _ref_state(norm, s)),
        (nz.normalize_state(s[0, 0].tolist()), _ref_state(norm, s[0, 0].tolist())),
        (nz.normalize_actions(a64), _ref_norm_actions(norm, a64)),
        (nz.unnormalize_actions(a64), _ref_unnorm_actions(norm, a64)),
    ):
        assert got.dtype == want.dtype == np.float32 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)
    if mode == "quantile":
        assert np.isclose(np.abs(nz.normalize_state(s)).max(), 1.0) == clip  # the data overshoots q01..q99
    if mode != "none":
        np.testing.assert_array_equal(nz.normalize_actions(a)[..., 6], a[..., 6])  # the gripper is kept
    if mode == "mean_std" or (mode == "quantile" and not clip):  # invertible (nothing clipped off)
        np.testing.assert_allclose(nz.unnormalize_actions(nz.normalize_actions(a)), a, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("mode,clip", [c for c in CASES if c[0] != "none"])
def test_jnp_path_inside_jit_equals_the_functions_the_evaluator_called(mode, clip):
    """The evaluator called `normalize` / `unnormalize` with `xp=jnp` inside its jitted loop."""
    norm = _asset(mode, clip, seed=5)
    nz, st = Normalizer.from_asset(norm), stats_from_asset(norm)
    s, a = jnp.asarray(_data((4, STATE_DIM))), jnp.asarray(_data((4, 16, 7), seed=7))
    got = jax.jit(
        lambda s, a: (nz.normalize_state(s, xp=jnp), nz.normalize_actions(a, xp=jnp), nz.unnormalize_actions(a, xp=jnp))
    )(s, a)
    want = jax.jit(
        lambda s, a: (
            normalize(s, st.state, mode, clip=clip, xp=jnp),
            normalize(a, st.actions, mode, binary_dims=GRIPPER_DIMS, clip=clip, xp=jnp),
            unnormalize(a, st.actions, mode, binary_dims=GRIPPER_DIMS, xp=jnp),
        )
    )(s, a)
    for g, w, ref in zip(got, want, (_ref_state(norm, s), _ref_norm_actions(norm, a), _ref_unnorm_actions(norm, a))):
        assert g.dtype == jnp.float32
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
        np.testing.assert_allclose(np.asarray(g), ref, rtol=1e-5, atol=1e-5)  # and the numpy path


@pytest.mark.parametrize("asset", [None, {}])
def test_without_statistics_everything_passes_through(asset):
    nz = Normalizer.from_asset(asset)
    assert nz.stats is None and nz.mode == "none" and nz.state_dim is None
    s = np.arange(6.0).reshape(2, 3)  # float64, any size: nothing to check it against
    assert nz.normalize_state(s) is s and nz.normalize_state(None) is None
    assert nz.normalize_actions(s).dtype == np.float32  # as Policy did
    assert nz.unnormalize_actions(s).dtype == np.float64  # dtype kept, as Policy did
    x = jnp.ones((2, 7))
    assert nz.normalize_state(x, xp=jnp) is x and nz.unnormalize_actions(x, xp=jnp) is x
    assert nz.normalize_actions(x, xp=jnp) is x
    np.testing.assert_array_equal(nz.normalize_actions(s), _ref_norm_actions(asset, s))
    np.testing.assert_array_equal(nz.unnormalize_actions(s), _ref_unnorm_actions(asset, s))


def test_wrong_state_size_names_both_sizes():
    nz = Normalizer.from_asset(_asset())
    with pytest.raises(DataError, match=rf"^state has 5 dims, the policy's statistics have {STATE_DIM}$"):
        nz.normalize_state(np.zeros((2, 5)))
    with pytest.raises(DataError, match=rf"state has 12 dims, the policy's statistics have {STATE_DIM}"):
        nz.normalize_state(jnp.zeros((2, 12)), xp=jnp)


def test_bad_assets_are_data_errors():
    with pytest.raises(DataError, match="key 'normalization': unknown normalisation mode 'minmax'"):
        Normalizer.from_asset(_asset("minmax"))
    bad = _asset()
    del bad["normalization"]
    with pytest.raises(DataError, match="key 'normalization': norm stats asset lacks the normalisation mode"):
        Normalizer.from_asset(bad)
    assert Normalizer.from_asset({k: v for k, v in _asset().items() if k != "clip_normalized"}).clip  # default on


def _policy(norm):
    """A Policy for its unit methods only (no params: nothing is initialised or compiled)."""
    return Policy(None, None, sim_policy_config(STATE_DIM), SDATConfig(), norm_stats=norm)


@pytest.mark.parametrize("mode,clip", [("quantile", True), ("mean_std", False)])
def test_policy_uses_its_normalizer(mode, clip):
    norm = _asset(mode, clip, seed=2)
    p = _policy(norm)
    assert (p.normalizer.mode, p.normalizer.clip, p.normalizer.state_dim) == (mode, clip, STATE_DIM)
    s, a = _data((3, STATE_DIM)), _data((3, 16, 7))
    np.testing.assert_array_equal(p.normalize_state(s), _ref_state(norm, s))
    np.testing.assert_array_equal(p.normalize_actions(a), _ref_norm_actions(norm, a))
    np.testing.assert_array_equal(p.unnormalize_actions(a), _ref_unnorm_actions(norm, a))
    with pytest.raises(ObservationError, match=rf"^state has 4 dims, the policy's statistics have {STATE_DIM}$"):
        p.normalize_state(np.zeros((1, 4)))
    assert _policy(None).normalizer.stats is None
