"""Frozen DINOv2 (HF layout): weights written in HF's safetensors layout are loaded and the forward
matches a float64 numpy implementation of HF `Dinov2Model`, whose position-embedding interpolation is
done by Pillow's antialiased bicubic resize (what torch's `antialias=True` bicubic reproduces), not by
our matrices. Real DINOv2 weights cannot be downloaded here; the tiny random model exercises the path."""

import json
from math import erf

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.models.dinov2 import (
    Dinov2,
    Dinov2Config,
    load_dinov2_params,
    resize_matrix,
)

CFG = dict(
    model_type="dinov2",
    hidden_size=32,
    num_hidden_layers=2,
    num_attention_heads=2,
    mlp_ratio=4,
    patch_size=14,
    image_size=518,
    layer_norm_eps=1e-6,
    layerscale_value=1.0,
    hidden_act="gelu",
)


def pil_resize(a2d: np.ndarray, h: int, w: int) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.fromarray(a2d.astype(np.float32), mode="F").resize((w, h), Image.BICUBIC), np.float64)


@pytest.mark.parametrize("n_in,n_out", [(37, 16), (37, 37), (10, 23), (16, 7)])
def test_resize_matrix_matches_pillow(n_in, n_out):
    x = np.random.default_rng(0).normal(size=(n_in, 5))
    ours = resize_matrix(n_in, n_out) @ x
    ref = np.stack([pil_resize(np.repeat(x[:, j : j + 1], 3, axis=1), n_out, 3)[:, 1] for j in range(5)], 1)
    np.testing.assert_allclose(ours, ref, atol=1e-5)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    from safetensors.numpy import save_file

    d = tmp_path_factory.mktemp("dinov2")
    rng = np.random.default_rng(0)
    D, L = CFG["hidden_size"], CFG["num_hidden_layers"]
    g = CFG["image_size"] // CFG["patch_size"]
    r = lambda *s, scale=0.2: (rng.normal(size=s) * scale).astype(np.float32)  # noqa: E731
    w = {
        "embeddings.cls_token": r(1, 1, D),
        "embeddings.mask_token": r(1, D),
        "embeddings.position_embeddings": r(1, 1 + g * g, D),
        "embeddings.patch_embeddings.projection.weight": r(D, 3, 14, 14, scale=0.05),
        "embeddings.patch_embeddings.projection.bias": r(D),
        "layernorm.weight": 1 + r(D),
        "layernorm.bias": r(D),
    }
    for i in range(L):
        p = f"encoder.layer.{i}."
        for n in (
            "attention.attention.query",
            "attention.attention.key",
            "attention.attention.value",
            "attention.output.dense",
        ):
            w[p + n + ".weight"], w[p + n + ".bias"] = r(D, D), r(D)
        w[p + "mlp.fc1.weight"], w[p + "mlp.fc1.bias"] = r(4 * D, D), r(4 * D)
        w[p + "mlp.fc2.weight"], w[p + "mlp.fc2.bias"] = r(D, 4 * D), r(D)
        for n in ("norm1", "norm2"):
            w[p + n + ".weight"], w[p + n + ".bias"] = 1 + r(D), r(D)
        w[p + "layer_scale1.lambda1"], w[p + "layer_scale2.lambda1"] = 1 + r(D), 1 + r(D)
    save_file(w, str(d / "model.safetensors"))
    (d / "config.json").write_text(json.dumps(CFG))
    return d


def numpy_dinov2(model_dir, images):
    from safetensors.numpy import load_file

    w = {k: v.astype(np.float64) for k, v in load_file(str(model_dir / "model.safetensors")).items()}
    D, nh, eps, p = CFG["hidden_size"], CFG["num_attention_heads"], CFG["layer_norm_eps"], CFG["patch_size"]
    x = (images / 255.0 - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    b, H, W, _ = x.shape
    gh, gw = H // p, W // p
    patches = x.reshape(b, gh, p, gw, p, 3).transpose(0, 1, 3, 5, 2, 4).reshape(b, gh * gw, 3 * p * p)
    k = w["embeddings.patch_embeddings.projection.weight"].reshape(D, -1)
    t = patches @ k.T + w["embeddings.patch_embeddings.projection.bias"]
    pos = w["embeddings.position_embeddings"][0]
    g0 = int(round((pos.shape[0] - 1) ** 0.5))
    grid = pos[1:].reshape(g0, g0, D)
    grid = np.stack([pil_resize(grid[..., c], gh, gw) for c in range(D)], -1)
    t = np.concatenate([np.broadcast_to(w["embeddings.cls_token"], (b, 1, D)), t], 1)
    t = t + np.concatenate([pos[:1], grid.reshape(-1, D)], 0)[None]

    def ln(v, n):
        mu = v.mean(-1, keepdims=True)
        return (v - mu) / np.sqrt(((v - mu) ** 2).mean(-1, keepdims=True) + eps) * w[n + ".weight"] + w[n + ".bias"]

    lin = lambda v, n: v @ w[n + ".weight"].T + w[n + ".bias"]  # noqa: E731
    gelu = np.vectorize(lambda v: 0.5 * v * (1 + erf(v / np.sqrt(2))))
    n_tok = t.shape[1]
    for i in range(CFG["num_hidden_layers"]):
        q_ = f"encoder.layer.{i}."
        y = ln(t, q_ + "norm1")
        sp = lambda v: v.reshape(b, n_tok, nh, -1).transpose(0, 2, 1, 3)  # noqa: E731
        q, kk, v = (sp(lin(y, q_ + f"attention.attention.{n}")) for n in ("query", "key", "value"))
        s = q @ kk.transpose(0, 1, 3, 2) / np.sqrt(q.shape[-1])
        s = np.exp(s - s.max(-1, keepdims=True))
        a = ((s / s.sum(-1, keepdims=True)) @ v).transpose(0, 2, 1, 3).reshape(b, n_tok, D)
        t = t + lin(a, q_ + "attention.output.dense") * w[q_ + "layer_scale1.lambda1"]
        y = ln(t, q_ + "norm2")
        t = t + lin(gelu(lin(y, q_ + "mlp.fc1")), q_ + "mlp.fc2") * w[q_ + "layer_scale2.lambda1"]
    return ln(t, "layernorm")[:, 1:]


@pytest.mark.parametrize("size", [224, 518])
def test_forward_matches_independent_numpy(model_dir, size):
    cfg = Dinov2Config.from_dir(model_dir)
    imgs = np.random.default_rng(1).integers(0, 256, (2, size, size, 3)).astype(np.uint8)
    params = load_dinov2_params(model_dir)
    got = np.asarray(jax.jit(Dinov2(cfg).apply)({"params": params}, jnp.asarray(imgs)))
    ref = numpy_dinov2(model_dir, imgs.astype(np.float64))
    assert got.shape == ((2, (size // 14) ** 2, 32))
    rel = np.linalg.norm(got - ref) / np.linalg.norm(ref)
    assert rel < 1e-4, rel


def test_policy_with_frozen_dinov2(model_dir):
    from mint_jax.policy.config import ContextConfig, PolicyConfig
    from mint_jax.policy.model import MintPolicy
    from mint_jax.policy.observation import dummy_observation
    from mint_jax.policy.weights import init_policy_params
    from mint_jax.train.policy import frozen_labels

    ctx = ContextConfig(
        vision="dinov2",
        dinov2_path=str(model_dir),
        image_size=(112, 112),
        patch=14,
        cameras=("primary",),
        text="none",
        state_dim=4,
    )
    cfg = PolicyConfig(
        context=ctx, width=32, depth=1, num_heads=2, head_dim=8, mlp_dim=32, codebook_size=16, code_dim=4
    )
    params = init_policy_params(cfg, jax.random.PRNGKey(0))
    enc = params["context"]["dinov2_encoder"]["dinov2"]
    np.testing.assert_array_equal(
        enc["encoder_layer_1"]["mlp_fc1"]["kernel"],
        load_dinov2_params(model_dir)["encoder_layer_1"]["mlp_fc1"]["kernel"],
    )
    assert all(jax.tree.leaves(frozen_labels(params)["context"]["dinov2_encoder"]))
    ctx_tokens, valid, _ = jax.jit(
        lambda p, o: MintPolicy(cfg).apply({"params": p}, o, method=MintPolicy.encode_context)
    )(params, jax.tree.map(jnp.asarray, dummy_observation(cfg, 2)))
    assert ctx_tokens.shape == (2, 64 + 1, 32) and bool(valid.all())


def test_siglip_plus_dinov2_concatenates_patch_features(model_dir):
    """The paper's MINT-30M vision: SigLIP and DINOv2 patch features side by side (OpenVLA-style)."""
    from mint_jax.policy.config import ContextConfig
    from mint_jax.policy.context import ContextEncoder
    from tests.fixtures import fixture_path

    sig = str(fixture_path("openpi_pi05_tiny", "pi05_tiny_base"))
    ctx = ContextConfig(
        vision="siglip+dinov2",
        vision_encoder_path=sig,
        dinov2_path=str(model_dir),
        image_size=(224, 224),
        patch=14,
        cameras=("primary",),
        text="none",
        state_dim=0,
    )
    imgs = jnp.asarray(np.random.default_rng(0).integers(0, 256, (1, 224, 224, 3)).astype(np.uint8))
    enc = ContextEncoder(ctx, 16)
    obs = {"images": {"primary": imgs}, "image_masks": {"primary": jnp.ones(1, bool)}}
    params = jax.eval_shape(lambda: enc.init(jax.random.PRNGKey(0), obs))["params"]
    assert {"vision_encoder", "dinov2_encoder"} <= set(params)
    # the projection sees SigLIP width 32 + DINOv2 width 32 per patch
    assert params["vision_norm"]["scale"].shape == (64,)
    assert params["vision_proj_0"]["kernel"].shape == (64, 16)
    tokens, valid, _ = jax.eval_shape(lambda p: enc.apply({"params": p}, obs), params)
    assert tokens.shape == (1, 256, 16)
