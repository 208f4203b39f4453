"""Action layout is configuration: 7-D single arm and 14-D bimanual models build, train-step and
decode with their grippers as binary branches outside the spectral terms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.tokenizer.api import raw_to_actions
from mint_jax.tokenizer.config import ActionLayout, SDATConfig
from mint_jax.tokenizer.losses import sdat_loss, spectral_term
from mint_jax.tokenizer.model import SDAT


def _cfg(layout, **kw):
    return SDATConfig(
        horizon=8,
        layout=layout,
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        d_embed=4,
        codebook_size=32,
        code_dim=8,
        scales=(1, 2, 4),
        dropout=0.1,
        **kw,
    )


LAYOUTS = {"single_arm": ActionLayout.single_arm(), "bimanual": ActionLayout.bimanual()}


@pytest.fixture(scope="module", params=list(LAYOUTS))
def model(request):
    cfg = _cfg(LAYOUTS[request.param])
    a = np.random.default_rng(0).normal(size=(4, 8, cfg.action_dim)).astype(np.float32)
    for d in cfg.layout.grippers:
        a[..., d] = np.where(a[..., d] > 0, 1.0, -1.0)
    params = jax.jit(SDAT(cfg).init)(jax.random.PRNGKey(0), jnp.asarray(a))["params"]
    return cfg, params, jnp.asarray(a), jax.jit(SDAT(cfg).apply)({"params": params}, jnp.asarray(a))


def test_shapes_and_branches(model):
    cfg, params, a, out = model
    g = len(cfg.layout.grippers)
    assert cfg.layout.num_branches == 2 * g + g  # pos/rot groups per arm + one gripper each
    emb = params["patchwise_embed"]
    assert {f"grip{i}_embed" if g > 1 else "grip_embed" for i in range(g)} <= set(emb)
    assert params["encoder"]["conv_in"]["kernel"].shape == (3, cfg.d_embed, cfg.ch)  # grouped by branch
    assert out["xhat"].shape == (4, 8, cfg.layout.output_dim)
    assert cfg.layout.output_dim == len(cfg.layout.continuous_dims) + 2 * g
    assert [i.shape for i in out["idx"]] == [(4, 1), (4, 2), (4, 4)]


def test_train_step_gradients_reach_every_branch(model):
    cfg, params, a, _ = model
    m = SDAT(cfg)

    def loss(p):
        out = m.apply({"params": p}, a, train=True, rngs={"dropout": jax.random.PRNGKey(1)})
        return sdat_loss(cfg, out, a)

    (total, terms), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
    assert np.isfinite(float(total))
    n_grip = len(cfg.layout.grippers)
    ce = [k for k in terms if k.startswith("ce_grip")]
    assert len(ce) == n_grip
    for name in g["patchwise_proj"]:
        assert float(jnp.abs(g["patchwise_proj"][name]["kernel"]).sum()) > 0, name


def test_grippers_are_outside_the_spectral_term(model):
    cfg, _, a, out = model
    x = out["xhat"]
    n = len(cfg.layout.continuous_dims)
    x2 = x.at[..., n:].add(100.0)  # gripper logits only
    a2 = a.at[..., np.asarray(cfg.layout.grippers)].multiply(-1.0)
    for k in range(cfg.num_scales):
        assert float(spectral_term(cfg, x, a, k)) == float(spectral_term(cfg, x2, a2, k))


def test_raw_to_actions_puts_dims_back_in_place():
    cfg = _cfg(ActionLayout.bimanual())
    n = len(cfg.layout.continuous_dims)
    raw = np.zeros((1, 8, cfg.layout.output_dim), np.float32)
    raw[..., :n] = np.arange(n)  # continuous outputs in branch order
    raw[..., n + 1] = 5.0  # left gripper: class 1
    raw[..., n + 2] = 5.0  # right gripper: class 0
    act = np.asarray(raw_to_actions(cfg, jnp.asarray(raw)))[0, 0]
    np.testing.assert_array_equal(act[list(cfg.layout.continuous_dims)], np.arange(n))
    assert act[6] == 1.0 and act[13] == -1.0


def test_bad_layouts_and_widths():
    with pytest.raises(ConfigError, match="exactly once"):
        ActionLayout(groups=(("pos", (0, 1, 2)),), grippers=(2,))
    with pytest.raises(ConfigError, match="branches"):
        _cfg(ActionLayout.bimanual()).__class__(layout=ActionLayout.bimanual(), ch=40)
    with pytest.raises(ConfigError, match="latent length"):
        SDATConfig(scales=(1, 2, 8))
