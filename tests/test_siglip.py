"""SigLIP with openpi's tree against openpi's own outputs (π0.5 tiny fixture), both checkpoint layouts,
and the policy's frozen-SigLIP vision option."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.interop.openpi import OpenpiCheckpointError, load_params, siglip_config
from mint_jax.models.siglip import SigLIP, SigLIPConfig, to_unit_range
from tests.fixtures import fixture_path

CAMS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")


@pytest.fixture(scope="module")
def fx():
    return fixture_path("openpi_pi05_tiny")


@pytest.mark.parametrize("layout", ["released", "training"])
def test_siglip_matches_openpi(fx, layout):
    path = fx / ("pi05_tiny_base" if layout == "released" else "checkpoints/pi05_tiny_fixture/fixture/0")
    img = load_params(path, subtree=("PaliGemma", "img"))
    cfg = siglip_config(str(path), head=True)
    assert cfg == SigLIPConfig(width=32, depth=2, mlp_dim=64, num_heads=2, patch=14, image_size=224, head_dim=64)
    ref, inp = np.load(fx / "reference_f32.npz"), np.load(fx / "inputs.npz")
    fwd = jax.jit(SigLIP(cfg).apply)
    for cam in CAMS:
        tokens, extra = fwd({"params": img}, to_unit_range(jnp.asarray(inp[f"image/{cam}"])))
        for got, key in ((tokens, "tokens"), (extra["pre_logits_2d"], "pre_logits_2d")):
            r = ref[f"siglip/{cam}/{key}"]
            rel = np.linalg.norm(np.asarray(got) - r) / np.linalg.norm(r)
            assert rel < 1e-4, (cam, key, rel)


def test_real_so400m_tree_shapes(fx):
    """Our So400m/14 tree has exactly the shapes of the real π0.5 `PaliGemma/img` (eval_shape only)."""
    import json

    real = json.loads((fx / "param_tree_real_pi05.json").read_text())
    want = {k[len("PaliGemma/img/") :]: tuple(v["shape"]) for k, v in real.items() if k.startswith("PaliGemma/img/")}
    shapes = jax.eval_shape(
        lambda: SigLIP(SigLIPConfig.so400m()).init(jax.random.PRNGKey(0), jnp.zeros((1, 224, 224, 3)))["params"]
    )
    have = {"/".join(k.key for k in kp): tuple(v.shape) for kp, v in jax.tree_util.tree_flatten_with_path(shapes)[0]}
    assert have == want


def test_missing_params_item(tmp_path):
    with pytest.raises(OpenpiCheckpointError, match="no openpi 'params' item"):
        load_params(tmp_path)


def test_policy_with_frozen_siglip(fx):
    from mint_jax.policy import decode
    from mint_jax.policy.config import ContextConfig, PolicyConfig
    from mint_jax.policy.model import MintPolicy
    from mint_jax.policy.observation import dummy_observation
    from mint_jax.policy.weights import init_policy_params
    from mint_jax.tokenizer.config import ActionLayout, SDATConfig
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train.policy import frozen_labels

    path = str(fx / "pi05_tiny_base")
    ctx = ContextConfig(
        vision="siglip",
        vision_encoder_path=path,
        image_size=(224, 224),
        patch=14,
        cameras=("primary",),
        text="none",
        state_dim=4,
    )
    cfg = PolicyConfig(
        context=ctx, width=32, depth=1, num_heads=2, head_dim=8, mlp_dim=32, codebook_size=16, code_dim=4
    )
    params = init_policy_params(cfg, jax.random.PRNGKey(0))
    enc = params["context"]["vision_encoder"]
    assert "head" not in enc  # pre-logit features are used
    src = load_params(path, subtree=("PaliGemma", "img"))
    np.testing.assert_array_equal(enc["embedding"]["kernel"], src["embedding"]["kernel"])
    assert all(jax.tree.leaves(frozen_labels(params)["context"]["vision_encoder"]))
    scfg = SDATConfig(
        horizon=8,
        layout=ActionLayout.single_arm(gripper_threshold=0.5, gripper_values=(0.0, 1.0)),
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        codebook_size=16,
        code_dim=4,
        scales=(1, 2, 4),
    )
    tok = jax.jit(SDAT(scfg).init)(jax.random.PRNGKey(1), jnp.zeros((1, 8, 7)))["params"]
    obs = dummy_observation(cfg, 2)
    obs["images"]["primary"] = np.asarray(np.load(fx / "inputs.npz")["image/base_0_rgb"])
    out = decode.generate_fn(MintPolicy(cfg), SDAT(scfg), decode.GREEDY)(
        {"policy": params, "tokenizer": tok}, jax.tree.map(jnp.asarray, obs), jax.random.PRNGKey(0)
    )
    assert out["actions"].shape == (2, 8, 7) and np.isfinite(np.asarray(out["actions"])).all()


def test_variants():
    assert SigLIPConfig.variant("So400m/14", head_dim=2048) == SigLIPConfig.so400m()
    b = SigLIPConfig.variant("B/16")
    assert (b.width, b.depth, b.num_heads, b.num_patches) == (768, 12, 12, 196)
    with pytest.raises(ValueError, match="unknown SigLIP variant 'H/14'"):
        SigLIPConfig.variant("H/14")


def test_damaged_metadata_is_named(fx, tmp_path):
    import shutil

    dst = tmp_path / "ckpt"
    shutil.copytree(fx / "pi05_tiny_base", dst)
    (dst / "params" / "_METADATA").write_text("{not json")
    with pytest.raises(OpenpiCheckpointError, match="cannot read the orbax metadata"):
        load_params(dst)


def test_remat_changes_neither_parameters_nor_gradients():
    """SigLIP's per-block rematerialisation (training memory, `models/remat.py`): the same parameter tree, the same
    outputs and gradients; an unknown policy is named."""
    from mint_jax.errors import ConfigError
    from mint_jax.models.remat import REMAT_POLICIES

    cfg = SigLIPConfig(image_size=28, patch=14, width=32, depth=2, mlp_dim=64, num_heads=2, head_dim=16)
    x = jax.random.uniform(jax.random.PRNGKey(1), (2, 28, 28, 3), minval=-1, maxval=1)
    params = SigLIP(cfg).init(jax.random.PRNGKey(0), x)

    def loss(p, remat):
        return jnp.sum(SigLIP(cfg, remat=remat).apply(p, x)[0] ** 2)

    ref = jax.grad(loss)(params, "none")
    assert "nothing_saveable" in REMAT_POLICIES  # the default; dots_saveable goes through the same nn.remat
    for r in ("nothing_saveable",):
        assert jax.tree.structure(SigLIP(cfg, remat=r).init(jax.random.PRNGKey(0), x)) == jax.tree.structure(params)
        np.testing.assert_allclose(loss(params, r), loss(params, "none"), rtol=1e-6)
        for a, b in zip(jax.tree.leaves(jax.grad(loss)(params, r)), jax.tree.leaves(ref)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6, err_msg=r)
    with pytest.raises(ConfigError, match="SigLIP remat must be one of"):
        SigLIP(cfg, remat="everything").init(jax.random.PRNGKey(0), x)
