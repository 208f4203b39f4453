"""normalize / unnormalize: modes, binary dims, round trips, openpi's reference values, xp backends."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.data import DataConfig, DatasetSpec, Loader
from mint_jax.data._tf import tf
from mint_jax.data.normalize import NormStats, Stats, normalize, unnormalize
from tests import rlds_reference as ref
from tests.fixtures import fixture_path, rlds_path

GRIPPER = (6,)


def _stats(seed=0, dim=7) -> Stats:
    """Hand-made statistics (not `Stats.of`), with distinct per-dim scales."""
    rng = np.random.default_rng(seed)
    mean = rng.normal(size=dim)
    std = rng.uniform(0.1, 2.0, size=dim)
    q01 = mean - 2.3 * std
    q99 = mean + rng.uniform(1.5, 3.0, size=dim) * std
    return Stats(mean=mean, std=std, q01=q01, q99=q99)


def _x(seed=1, shape=(5, 4, 7), scale=3.0) -> np.ndarray:
    x = np.random.default_rng(seed).normal(size=shape) * scale
    x[..., 6] = np.random.default_rng(seed + 1).integers(0, 2, size=shape[:-1])  # binary gripper
    return x.astype(np.float32)


def _openpi_norm(x, s: Stats, mode):
    x = np.asarray(x, np.float64)
    if mode == "mean_std":
        return (x - s.mean) / (s.std + 1e-6)
    return (x - s.q01) / (s.q99 - s.q01 + 1e-6) * 2.0 - 1.0


@pytest.mark.parametrize("xp", [np, jnp, tf], ids=["numpy", "jax", "tf"])
def test_mode_none_is_identity(xp):
    x = _x()
    xx = xp.asarray(x) if xp is not tf else tf.constant(x)
    for y in (
        normalize(xx, _stats(), "none", binary_dims=GRIPPER, xp=xp),
        normalize(xx, None, "quantile", xp=xp),
        unnormalize(xx, _stats(), "none", binary_dims=GRIPPER, xp=xp),
    ):
        np.testing.assert_array_equal(np.asarray(y), x)


@pytest.mark.parametrize("mode", ["mean_std", "quantile"])
def test_formulas(mode):
    s, x = _stats(), _x()
    y = normalize(x, s, mode)
    assert y.dtype == np.float32 and y.shape == x.shape
    np.testing.assert_allclose(y, _openpi_norm(x, s, mode), rtol=1e-6, atol=1e-6)
    assert not np.allclose(y, x)


def test_quantile_maps_q01_q99_to_minus_one_one():
    s = _stats()
    y = normalize(np.stack([s.q01, s.q99]), s, "quantile")
    np.testing.assert_allclose(y[0], -1.0, atol=1e-12)
    np.testing.assert_allclose(y[1], 1.0, atol=1e-5)  # the 1e-6 epsilon


def test_quantile_clip():
    s, x = _stats(), _x(scale=10.0)
    unclipped = normalize(x, s, "quantile", clip=False)
    assert np.abs(unclipped).max() > 1.5
    clipped = normalize(x, s, "quantile", clip=True)
    assert clipped.min() >= -1.0 and clipped.max() <= 1.0
    np.testing.assert_array_equal(clipped, np.clip(unclipped, -1.0, 1.0))


@pytest.mark.parametrize("xp", [np, jnp, tf], ids=["numpy", "jax", "tf"])
@pytest.mark.parametrize("mode", ["mean_std", "quantile"])
def test_binary_dims_never_normalized(mode, xp):
    s, x = _stats(), _x()
    xx = x if xp is np else (jnp.asarray(x) if xp is jnp else tf.constant(x))
    y = np.asarray(normalize(xx, s, mode, binary_dims=GRIPPER, clip=True, xp=xp))
    np.testing.assert_array_equal(y[..., 6], x[..., 6])
    assert not np.allclose(y[..., :6], x[..., :6])
    np.testing.assert_allclose(y[..., :6], np.asarray(normalize(x, s, mode, clip=True))[..., :6], rtol=1e-5, atol=1e-5)
    yy = y if xp is np else (jnp.asarray(y) if xp is jnp else tf.constant(y))
    back = np.asarray(unnormalize(yy, s, mode, binary_dims=GRIPPER, xp=xp))
    np.testing.assert_array_equal(back[..., 6], x[..., 6])


@pytest.mark.parametrize("mode", ["mean_std", "quantile"])
def test_round_trip(mode):
    s = _stats()
    x64 = _x().astype(np.float64)
    np.testing.assert_allclose(
        unnormalize(normalize(x64, s, mode, binary_dims=GRIPPER), s, mode, binary_dims=GRIPPER),
        x64,
        rtol=1e-12,
        atol=1e-12,
    )
    x32 = _x()
    for xp, wrap in ((np, np.asarray), (jnp, jnp.asarray), (tf, tf.constant)):
        back = unnormalize(normalize(wrap(x32), s, mode, xp=xp), s, mode, xp=xp)
        np.testing.assert_allclose(np.asarray(back), x32, rtol=1e-5, atol=1e-5, err_msg=str(xp))


@pytest.mark.parametrize("mode", ["mean_std", "quantile"])
@pytest.mark.parametrize("clip", [False, True])
def test_numpy_jax_tf_agree(mode, clip):
    s, x = _stats(), _x(scale=5.0)
    y_np = normalize(x, s, mode, binary_dims=GRIPPER, clip=clip)
    y_jax = normalize(jnp.asarray(x), s, mode, binary_dims=GRIPPER, clip=clip, xp=jnp)
    y_tf = normalize(tf.constant(x), s, mode, binary_dims=GRIPPER, clip=clip, xp=tf)
    assert isinstance(y_jax, jnp.ndarray) and y_jax.dtype == jnp.float32
    assert isinstance(y_tf, tf.Tensor) and y_tf.dtype == tf.float32
    np.testing.assert_allclose(np.asarray(y_jax), y_np, rtol=1e-5, atol=2e-6)
    np.testing.assert_allclose(y_tf.numpy(), y_np, rtol=1e-5, atol=2e-6)
    u_np = unnormalize(y_np, s, mode, binary_dims=GRIPPER)
    u_jax = unnormalize(jnp.asarray(y_np), s, mode, binary_dims=GRIPPER, xp=jnp)
    u_tf = unnormalize(tf.constant(y_np), s, mode, binary_dims=GRIPPER, xp=tf)
    np.testing.assert_allclose(np.asarray(u_jax), u_np, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(u_tf.numpy(), u_np, rtol=1e-5, atol=1e-5)


def test_unknown_mode_raises():
    with pytest.raises(ValueError, match="minmax"):
        normalize(_x(), _stats(), "minmax")
    with pytest.raises(ValueError, match="minmax"):
        unnormalize(_x(), _stats(), "minmax")


# --------------------------------------------------------------------- openpi's reference values


@pytest.fixture(scope="module")
def openpi():
    root = fixture_path("openpi_pi05_tiny")
    ns = NormStats.load(
        root / "checkpoints" / "pi05_tiny_fixture" / "fixture" / "0" / "assets" / "fixture_robot" / "norm_stats.json"
    )
    return ns, dict(np.load(root / "reference_transforms.npz"))


def test_openpi_reference_fp64_bit_exact(openpi):
    """openpi's Normalize (quantile) on the same inputs in float64: identical values."""
    ns, r = openpi
    state = normalize(r["raw_state"].astype(np.float64), ns.state, "quantile", clip=False)
    actions = normalize(r["raw_actions"].astype(np.float64), ns.actions, "quantile", clip=False)
    np.testing.assert_array_equal(state, r["norm_state"])
    np.testing.assert_array_equal(actions, r["norm_actions"])
    assert np.abs(r["norm_actions"]).max() > 1.0, "reference is unclipped"


def test_openpi_reference_unnormalize(openpi):
    ns, r = openpi
    s = unnormalize(r["norm_state"], ns.state, "quantile")
    a = unnormalize(r["norm_actions"], ns.actions, "quantile")
    np.testing.assert_allclose(s, r["unnorm_padded_state"][:8], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a, r["unnorm_padded_actions"][:, :7], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s, r["raw_state"], rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("xp", [np, jnp, tf], ids=["numpy", "jax", "tf"])
def test_openpi_reference_float32_backends(openpi, xp):
    ns, r = openpi
    wrap = {np: np.asarray, jnp: jnp.asarray, tf: tf.constant}[xp]
    for key, stats in (("state", ns.state), ("actions", ns.actions)):
        raw = r[f"raw_{key}"]
        assert raw.dtype == np.float32
        y = np.asarray(normalize(wrap(raw), stats, "quantile", clip=False, binary_dims=(), xp=xp))
        assert y.dtype == np.float32
        np.testing.assert_allclose(y, r[f"norm_{key}"], rtol=1e-5, atol=1e-6, err_msg=key)
        back = np.asarray(unnormalize(wrap(y), stats, "quantile", xp=xp))
        np.testing.assert_allclose(back, raw, rtol=1e-5, atol=1e-5, err_msg=key)


# ------------------------------------------------------------------- normalisation in the pipeline


def _ref_stats(x):
    x = np.asarray(x, np.float64)
    return Stats(x.mean(0), x.std(0), np.quantile(x, 0.01, axis=0), np.quantile(x, 0.99, axis=0))


@pytest.mark.parametrize("mode,clip", [("quantile", True), ("quantile", False), ("mean_std", True)])
def test_pipeline_normalizes_state_and_actions(mode, clip):
    """Loader output = independent stats + formula applied to independent canonical chunks (H=4,
    pad 'hold'); gripper dim untouched; state normalised in every dim; only quantile clips."""
    name, h = ref.LIBERO_SPATIAL, 4
    cfg = DataConfig(
        datasets=(DatasetSpec(str(rlds_path(name))),),
        horizon=h,
        batch_size=64,
        normalization=mode,
        clip_normalized=clip,
        actions_only=True,
        shuffle=False,
        repeat=False,
    )
    frames = ref.frames_of(Loader(cfg, process_index=0, process_count=1))
    state, actions = ref.all_frames([name])
    s_state, s_act = _ref_stats(state), _ref_stats(actions)
    canon = ref.canonical(name)
    assert len(frames) == len(actions)
    for (_, eid, t), f in frames.items():
        ep = canon[eid]
        chunk, _ = ref.chunk_reference(ep["actions"], t, h, "hold")
        want_a = _openpi_norm(chunk, s_act, mode)
        want_s = _openpi_norm(ep["state"][t], s_state, mode)
        if mode == "quantile" and clip:
            want_a, want_s = np.clip(want_a, -1, 1), np.clip(want_s, -1, 1)
        want_a[:, 6] = chunk[:, 6]
        np.testing.assert_allclose(f["actions"], want_a, rtol=1e-5, atol=1e-5, err_msg=f"{eid} {t}")
        np.testing.assert_allclose(f["state"], want_s, rtol=1e-5, atol=1e-5, err_msg=f"{eid} {t}")
    all_a = np.stack([f["actions"] for f in frames.values()])
    assert set(np.unique(all_a[..., 6]).tolist()) == {0.0, 1.0}
    if mode == "quantile":
        assert (np.abs(all_a[..., :6]).max() <= 1.0) == clip


def test_min_range_widens_only_near_constant_dims():
    rng = np.random.default_rng(0)
    x = np.stack(
        [
            rng.uniform(0.4, 0.6, 5000),  # a cube's x: 20 cm of spread
            0.02 + rng.uniform(-3e-4, 3e-4, 5000),  # a resting cube's height: contact noise
            np.full(5000, 0.001),
        ],
        axis=1,
    )  # the target's height: constant
    plain, wide = Stats.of(x), Stats.of(x, min_range=0.01)
    np.testing.assert_array_equal(wide.q01[0], plain.q01[0])
    np.testing.assert_array_equal(wide.q99[0], plain.q99[0])
    np.testing.assert_allclose(wide.q99[1:] - wide.q01[1:], 0.01)
    np.testing.assert_allclose((wide.q99 + wide.q01)[1:] / 2, (plain.q99 + plain.q01)[1:] / 2)
    np.testing.assert_array_equal(wide.mean, plain.mean)
    # the noise used to fill [-1, 1]; widened, it stays within +-0.06 of the midpoint
    assert np.abs(normalize(x, plain, "quantile", clip=True)[:, 1]).max() > 0.9
    assert np.abs(normalize(x, wide, "quantile", clip=True)[:, 1:]).max() < 0.07
