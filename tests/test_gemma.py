"""Gemma (mixture-of-experts attention) and the PaliGemma prefix against openpi's own outputs
(π0.5 tiny fixture), float32 within 1e-4 relative and bfloat16 within bf16 tolerance; the real
π0.5 tree's shapes from `eval_shape` alone."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.interop.openpi import load_params
from mint_jax.models import gemma
from mint_jax.models.paligemma import (
    PaliGemma,
    PaliGemmaConfig,
    prefix_attention,
    prefix_positions,
)
from mint_jax.models.remat import REMAT_POLICIES
from mint_jax.models.siglip import to_unit_range
from tests.fixtures import fixture_path

CAMS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")


@pytest.fixture(scope="module")
def fx():
    return fixture_path("openpi_pi05_tiny")


@pytest.fixture(scope="module")
def pg_params(fx):
    return load_params(fx / "pi05_tiny_base", subtree=("PaliGemma",))


def _rel(got, ref, rows=None):
    got, ref = np.asarray(got, np.float32), np.asarray(ref, np.float32)
    if rows is not None:
        got, ref = got[rows], ref[rows]
    return float(np.linalg.norm(got - ref) / np.linalg.norm(ref))


def _inputs(fx):
    inp = np.load(fx / "inputs.npz")
    images = {c: to_unit_range(jnp.asarray(inp[f"image/{c}"])) for c in CAMS}
    masks = {c: jnp.asarray(inp[f"image_mask/{c}"]) for c in CAMS}
    return images, masks, jnp.asarray(inp["tokenized_prompt"]), jnp.asarray(inp["tokenized_prompt_mask"])


def _run(fx, pg_params, dtype, ref_name):
    """Prefix embed + prefix pass + joint (prefix + π0.5 suffix with adaRMS) + cached suffix pass."""
    ref = np.load(fx / ref_name)
    pg = PaliGemma(PaliGemmaConfig.dummy(expert_adarms=True), dtype=dtype, remat="none")
    params = {"params": jax.tree.map(lambda a: jnp.asarray(a, dtype), pg_params)}
    images, masks, tok, tok_mask = _inputs(fx)

    @jax.jit
    def fwd(params):
        x, valid = pg.apply(params, images, masks, tok, tok_mask, method=PaliGemma.embed_prefix)
        pos = prefix_positions(valid)
        (out, _), kv = pg.apply(params, [x, None], pos, prefix_attention(valid), method=PaliGemma.llm_call)
        sfx = jnp.asarray(ref["suffix/tokens"], dtype)
        cond = [None, jnp.asarray(ref["suffix/adarms_cond"], dtype)]
        jmask = jnp.asarray(ref["joint/attn_mask"])
        jvalid = jnp.concatenate([valid, jnp.asarray(ref["suffix/input_mask"])], axis=1)
        (jp, js), _ = pg.apply(params, [x, sfx], prefix_positions(jvalid), jmask, cond, method=PaliGemma.llm_call)
        (_, cs), _ = pg.apply(
            params,
            [None, sfx],
            jnp.asarray(ref["cached/positions"]),
            jnp.asarray(ref["cached/attn_mask"]),
            cond,
            kv,
            method=PaliGemma.llm_call,
        )
        return x, valid, pos, out, kv, jp, js, cs

    x, valid, pos, out, kv, jp, js, cs = fwd(params)
    np.testing.assert_array_equal(np.asarray(valid), ref["prefix/input_mask"])
    np.testing.assert_array_equal(np.asarray(pos), ref["prefix/positions"])
    rows = ref["prefix/input_mask"]
    return (
        ref,
        rows,
        {
            "prefix/tokens": (x, rows),
            "prefix/llm_out": (out, rows),
            "prefix/kv_cache_k": (kv[0], (slice(None),) + (rows,)),
            "prefix/kv_cache_v": (kv[1], (slice(None),) + (rows,)),
            "joint/prefix_out": (jp, rows),
            "joint/suffix_out": (js, None),
            "cached/suffix_out": (cs, None),
        },
    )


def test_prefix_joint_cached_float32(fx, pg_params):
    ref, _, got = _run(fx, pg_params, jnp.float32, "reference_f32.npz")
    for key, (val, rows) in got.items():
        assert _rel(val, ref[key], rows) < 1e-4, (key, _rel(val, ref[key], rows))


def test_prefix_joint_cached_bfloat16(fx, pg_params):
    """openpi's serving path (bf16 params, bf16 compute); tolerance: bf16 vs f32 of the same model is
    ≈8% on llm_out (manifest), so a correct bf16 path lands well inside 3% of openpi's own bf16."""
    ref, _, got = _run(fx, pg_params, jnp.bfloat16, "reference_bf16.npz")
    for key, (val, rows) in got.items():
        assert _rel(val, ref[key], rows) < 3e-2, (key, _rel(val, ref[key], rows))


def test_real_pi05_llm_tree(fx):
    """eval_shape of our mixture Gemma with π0.5's sizes gives exactly the real `PaliGemma/llm` tree."""
    real = json.loads((fx / "param_tree_real_pi05.json").read_text())
    want = {k[len("PaliGemma/llm/") :]: tuple(v["shape"]) for k, v in real.items() if k.startswith("PaliGemma/llm/")}
    llm = gemma.Gemma((gemma.get_config("gemma_2b"), gemma.get_config("gemma_300m")), adarms=(False, True))

    def init():
        x0, x1 = jnp.zeros((1, 4, 2048)), jnp.zeros((1, 2, 1024))
        return llm.init(
            jax.random.PRNGKey(0),
            [x0, x1],
            jnp.zeros((1, 6), jnp.int32),
            jnp.ones((1, 6, 6), bool),
            [None, jnp.zeros((1, 1024))],
        )["params"]

    def init_embed():
        return llm.init(jax.random.PRNGKey(0), jnp.zeros((1, 2), jnp.int32), method=gemma.Gemma.embed)["params"]

    shapes = {**jax.eval_shape(init), **jax.eval_shape(init_embed)}
    have = {"/".join(k.key for k in kp): tuple(v.shape) for kp, v in jax.tree_util.tree_flatten_with_path(shapes)[0]}
    assert have == want
    n = sum(int(np.prod(s)) for s in have.values())
    by = json.loads((fx / "manifest.json").read_text())["real_models"]["pi05"]["by_group"]
    assert n == by["PaliGemma/llm(expert0)"] + by["PaliGemma/llm(expert1 '_1')"]
    c2, c3 = gemma.get_config("gemma_2b"), gemma.get_config("gemma_300m")
    assert c2.num_params(gemma.PALIGEMMA_VOCAB_SIZE) + c3.num_params(adarms=True) == n


def test_rope_is_a_rotation():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 5, 3, 8))
    pos = jnp.broadcast_to(jnp.arange(5), (2, 5))
    y = gemma.apply_rope(x, pos)
    np.testing.assert_allclose(np.linalg.norm(y, axis=-1), np.linalg.norm(x, axis=-1), rtol=1e-5)
    np.testing.assert_allclose(y[:, 0], x[:, 0], rtol=1e-6)  # position 0 is the identity
    # relative: <rope(q, i), rope(k, j)> depends on i - j only
    q, k = x[:1, :1], x[1:, :1]
    dots = [
        float(jnp.sum(gemma.apply_rope(q, jnp.array([[i]])) * gemma.apply_rope(k, jnp.array([[i + 2]]))))
        for i in range(3)
    ]
    np.testing.assert_allclose(dots, dots[0], rtol=1e-4)


def test_mask_shape_and_expert_errors():
    cfg = gemma.get_config("dummy")
    llm = gemma.Gemma((cfg, cfg), remat="none", vocab_size=16)
    x = jnp.zeros((1, 3, 64))
    with pytest.raises(ConfigError, match=r"attention mask has shape \(1, 3, 4\)"):
        llm.init(jax.random.PRNGKey(0), [x, None], jnp.zeros((1, 3), jnp.int32), jnp.ones((1, 3, 4), bool))
    with pytest.raises(ConfigError, match="unknown Gemma variant 'gemma_7b'"):
        gemma.get_config("gemma_7b")
    with pytest.raises(ConfigError, match="condition is missing"):
        gemma.Gemma((cfg, cfg), adarms=(False, True), remat="none", vocab_size=16).init(
            jax.random.PRNGKey(0), [x, x], jnp.zeros((1, 6), jnp.int32), jnp.ones((1, 6, 6), bool)
        )


def test_remat_policies_agree():
    """Rematerialisation changes memory, never values or gradients."""
    cfg = gemma.get_config("dummy")
    x = jax.random.normal(jax.random.PRNGKey(1), (2, 5, 64))
    pos, mask = jnp.broadcast_to(jnp.arange(5), (2, 5)), jnp.ones((2, 5, 5), bool)
    mods = {r: gemma.Gemma((cfg,), remat=r, vocab_size=16, dtype=jnp.float32) for r in REMAT_POLICIES}
    params = mods["none"].init(jax.random.PRNGKey(0), [x], pos, mask)

    def loss(p, m):
        return jnp.sum(m.apply(p, [x], pos, mask)[0][0] ** 2)

    ref = jax.grad(loss)(params, mods["none"])
    for r, m in mods.items():
        g = jax.grad(loss)(params, m)
        for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(ref)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=r)


@pytest.mark.parametrize("t", [5, 8])
def test_fused_attention_equals_einsum_with_padding(t):
    """The fused-kernel path (`attention="xla"` here; cuDNN on GPUs) pads odd sequence lengths to `FUSED_PAD` for
    cuDNN's backward; with a prefix-LM mask its outputs and gradients equal openpi's einsum attention."""
    cfg = gemma.get_config("dummy")
    x = jax.random.normal(jax.random.PRNGKey(1), (2, t, 64))
    pos = jnp.broadcast_to(jnp.arange(t), (2, t))
    prefix = jnp.array([3, t - 1])  # bidirectional prefix, then causal
    i = jnp.arange(t)
    mask = (i[None, None, :] <= jnp.maximum(i[None, :, None], prefix[:, None, None] - 1)) & (
        i[None, None, :] < jnp.array([t, t - 1])[:, None, None]  # sample 1: its last key is padding
    )
    mods = {a: gemma.Gemma((cfg,), vocab_size=16, dtype=jnp.float32, attention=a) for a in ("einsum", "xla")}
    params = mods["einsum"].init(jax.random.PRNGKey(0), [x], pos, mask)

    def out(p, m):
        return m.apply(p, [x], pos, mask)[0][0]

    ref, got = out(params, mods["einsum"]), out(params, mods["xla"])
    assert got.shape == ref.shape == (2, t, 64)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    g_ref, g = (jax.grad(lambda p, m=m: jnp.sum(out(p, m) ** 2))(params) for m in mods.values())
    scale = max(float(jnp.abs(b).max()) for b in jax.tree.leaves(g_ref))
    assert scale > 1e-3
    for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-5 * scale)
