"""SDAT's alternative layer implementations (`LayerImpl`, issue 29) compute the default's function.

Each conv path (lax with block-diagonal kernels, im2col, shift; the transposed conv by phases) against
`lax.conv_general_dilated` on random inputs, the one-pass GroupNorm against flax's, and the whole tokenizer of
an `sdat_dummy`-sized config (grouped levels, a strided downsample, the transposed-conv upsample, linear
attention, 1x1 grouped shortcuts) in f32: the same parameter tree, token indices exact, latents and
reconstructions within 1e-5 relative (max-abs error over max-abs reference); in bf16 the reconstruction from
the same tokens within bf16 rounding.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import linen as nn

from mint_jax.tokenizer.config import ActionLayout, SDATConfig
from mint_jax.tokenizer.layers import (
    ACCELERATOR_IMPL,
    LayerImpl,
    OnePassGroupNorm,
    conv1d,
    conv_transpose1d,
    default_impl,
    training_impl,
)
from mint_jax.tokenizer.model import SDAT

TOL = 1e-5
# every lever at least once at the model level ('lax_dense' is the lax conv with another kernel: the layer tests)
IMPLS = [LayerImpl(conv="im2col", norm="onepass"), LayerImpl(conv="shift", attn="reduce")]


def rel(x, y) -> float:
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    assert x.shape == y.shape, (x.shape, y.shape)
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))


@pytest.mark.parametrize("impl", ["lax_dense", "im2col", "shift"])
@pytest.mark.parametrize(
    "k,stride,padding,groups",
    [(3, 1, 1, 1), (3, 1, 1, 3), (1, 1, 0, 3), (3, 2, 1, 1), (5, 1, 2, 2), (3, 1, 0, 1), (1, 2, 0, 1)],
)
def test_conv1d_paths(impl, k, stride, padding, groups):
    rng = np.random.default_rng(k * 100 + stride * 10 + padding + groups)
    x = jnp.asarray(rng.normal(size=(3, 8, 6 * groups)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(k, 6, 4 * groups)), jnp.float32)
    kw = dict(stride=stride, padding=padding, groups=groups)
    ref = conv1d(x, w, impl="lax", **kw)
    assert rel(conv1d(x, w, impl=impl, **kw), ref) < TOL


@pytest.mark.parametrize("impl", ["im2col", "shift"])
@pytest.mark.parametrize("k,stride,padding", [(4, 2, 1), (2, 2, 0), (6, 3, 0), (4, 2, 2)])
def test_conv_transpose1d_paths(impl, k, stride, padding):
    rng = np.random.default_rng(k * 10 + stride + padding)
    x = jnp.asarray(rng.normal(size=(2, 5, 6)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(k, 7, 6)), jnp.float32)  # (K, O, I)
    ref = conv_transpose1d(x, w, stride=stride, padding=padding, impl="lax")
    out = conv_transpose1d(x, w, stride=stride, padding=padding, impl=impl)
    assert rel(out, ref) < TOL


def test_conv_transpose1d_is_torchs():
    """y[s*i + j - p] += x[i] @ W[j]^T (torch ConvTranspose1d), written out by hand."""
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=(2, 5, 3)), rng.normal(size=(4, 2, 3))
    y = np.zeros((2, 10 + 2, 2))
    for i in range(5):
        for j in range(4):
            y[:, 2 * i + j] += x[:, i] @ w[j].T
    ref = y[:, 1:-1]
    for impl in ("lax", "im2col", "shift"):
        out = conv_transpose1d(jnp.asarray(x, jnp.float32), jnp.asarray(w, jnp.float32), stride=2, padding=1, impl=impl)
        assert rel(out, ref) < TOL, impl


@pytest.mark.parametrize("groups,offset", [(8, 0.0), (1, 0.0), (8, 30.0)])
def test_onepass_group_norm(groups, offset):
    rng = np.random.default_rng(groups)
    x = jnp.asarray(offset + rng.normal(size=(4, 6, 16)), jnp.float32)
    ref_mod = nn.GroupNorm(num_groups=groups, epsilon=1e-6, use_fast_variance=False)
    params = ref_mod.init(jax.random.PRNGKey(0), x)
    params = jax.tree.map(lambda p: p + jnp.asarray(rng.normal(size=p.shape), p.dtype), params)
    out = OnePassGroupNorm(num_groups=groups, epsilon=1e-6).apply(params, x)
    assert rel(out, ref_mod.apply(params, x)) < TOL


@pytest.fixture(scope="module")
def tiny():
    """sdat_dummy's architecture (H 8, ch 24 x (1, 2), one res block, codebook 64 x 8), plain Xavier init so that
    activations are not tiny, and a second gripper so grouped levels have 4 branches."""
    layout = ActionLayout(groups=(("pos", (0, 1, 2)), ("rot", (3, 4, 5))), grippers=(6, 7))
    cfg = SDATConfig(
        horizon=8,
        layout=layout,
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        codebook_size=64,
        code_dim=8,
        scales=(1, 2, 4),
        init_gain=1.0,
    )
    rng = np.random.default_rng(1)
    a = rng.uniform(-1, 1, size=(16, cfg.horizon, cfg.action_dim)).astype(np.float32)
    a[..., [6, 7]] = np.sign(a[..., [6, 7]])
    a = jnp.asarray(a)

    # random parameters of the tree's shapes (nothing compiled): kernels at 1/sqrt(fan-in), norm scales near 1
    shapes = jax.eval_shape(lambda: SDAT(cfg).init(jax.random.PRNGKey(0), a[:2])["params"])

    def draw(path, leaf):
        name, shape = jax.tree_util.keystr(path), leaf.shape
        n = rng.normal(size=shape)
        if len(shape) >= 2:
            return n / np.sqrt(np.prod(shape[:-1]))
        return 1.0 + 0.1 * n if "scale" in name else 0.1 * n

    params = jax.tree_util.tree_map_with_path(lambda p, x: jnp.asarray(draw(p, x), jnp.float32), shapes)
    return cfg, params, a


def _run(cfg, params, a, dtype=jnp.float32, impl=None):
    m = SDAT(cfg, dtype=dtype, impl=impl or LayerImpl())

    @jax.jit
    def f(params, a):
        ap = {"params": params}
        f = m.apply(ap, a, method=SDAT.latent)
        idx = m.apply(ap, f, method=lambda m, f: m.quantizer(f)["idx"])
        return {"f": f, "idx": idx, "x": m.apply(ap, idx, method=SDAT.decode_indices)}

    return f(params, a)


def test_same_parameter_tree(tiny):
    cfg, params, a = tiny
    for impl in IMPLS:
        p = jax.eval_shape(lambda impl=impl: SDAT(cfg, impl=impl).init(jax.random.PRNGKey(0), a[:2])["params"])
        assert jax.tree.structure(p) == jax.tree.structure(params)
        assert jax.tree.map(lambda x: x.shape, p) == jax.tree.map(lambda x: x.shape, params)


@pytest.fixture(scope="module")
def reference(tiny):
    cfg, params, a = tiny
    return _run(cfg, params, a)


def test_tokenizer_paths_f32(tiny, reference):
    cfg, params, a = tiny
    ref = reference
    for impl in IMPLS:
        out = _run(cfg, params, a, impl=impl)
        for k in range(cfg.num_scales):
            np.testing.assert_array_equal(np.asarray(out["idx"][k]), np.asarray(ref["idx"][k]), err_msg=impl.spec())
        assert rel(out["f"], ref["f"]) < TOL, impl
        assert rel(out["x"], ref["x"]) < TOL, impl


def test_tokenizer_paths_bf16_decode(tiny, reference):
    """bf16: the same tokens decode to the f32 reconstruction about as closely on every path (bf16 rounding)."""
    cfg, params, a = tiny
    ref = reference
    dec = jax.jit(lambda p, i, m: m.apply({"params": p}, i, method=SDAT.decode_indices), static_argnums=2)
    base = rel(dec(params, ref["idx"], SDAT(cfg, dtype=jnp.bfloat16)), ref["x"])
    fast = rel(
        dec(params, ref["idx"], SDAT(cfg, dtype=jnp.bfloat16, impl=LayerImpl("shift", "onepass", "reduce"))), ref["x"]
    )
    assert base < 5e-2 and fast < max(2 * base, 1e-2), (base, fast)


def test_impl_parse():
    assert LayerImpl.parse("") == LayerImpl()
    assert LayerImpl.parse("conv=shift, norm=onepass") == LayerImpl(conv="shift", norm="onepass")
    assert LayerImpl.parse(LayerImpl(conv="im2col", attn="reduce").spec()) == LayerImpl(conv="im2col", attn="reduce")
    with pytest.raises(ValueError):
        LayerImpl(conv="winograd")
    with pytest.raises(ValueError):
        LayerImpl.parse("conv")


def test_default_impl_by_backend():
    """`SDAT(impl=None)`: the original paths on the CPU (what the release parity tests check), the measured faster
    exact ones on accelerators."""
    assert default_impl("cpu") == LayerImpl()
    assert default_impl("gpu") == ACCELERATOR_IMPL == LayerImpl(conv="lax_dense", attn="reduce")
    assert LayerImpl.parse("auto") == default_impl()


def test_training_impl_by_backend_and_in_the_train_step():
    """The tokenizer's train step computes with `training_impl()`: block-diagonal dense convs on the CPU too (the
    measured faster path there), so its compiled program has no grouped convolution left, while `SDAT(impl=None)`
    (inference, the release parity tests) keeps the grouped ones."""
    import re

    from mint_jax.configs.tokenizer import get_preset
    from mint_jax.train import tokenizer as tt

    assert training_impl("cpu") == LayerImpl(conv="lax_dense")
    assert training_impl("gpu") == ACCELERATOR_IMPL
    cfg = get_preset("sdat_sim_dummy")
    state = tt.init_train_state(cfg)
    actions = jnp.zeros((4, cfg.sdat.horizon, cfg.sdat.action_dim), jnp.float32)
    step = tt.make_train_step(cfg.sdat, cfg.optim, tt._struct(state["params"]))
    groups = lambda text: {int(g) for g in re.findall(r"feature_group_count = (\d+)", text)}  # noqa: E731
    assert groups(step.lower(state, actions, np.int32(10)).as_text()) == {1}
    forward = jax.jit(lambda p, a: SDAT(cfg.sdat).apply({"params": p}, a, method=SDAT.encode))
    assert max(groups(forward.lower(state["params"], actions).as_text())) > 1  # the inference path: grouped convs
