"""Next-scale policy model: cached decode == masked full pass, teacher forcing == autoregressive
inputs, forced tokens, best-of-N, conditioning variants, bad input. Random tiny models, no data."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.models.byte_text import PromptTooLongError, encode_texts
from mint_jax.policy import decode
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.policy.frozen_tokenizer import check_tokenizer
from mint_jax.policy.model import MintPolicy
from mint_jax.policy.observation import (
    ObservationError,
    dummy_observation,
    make_observation,
    trim_text_padding,
)
from mint_jax.policy.weights import init_policy_params
from mint_jax.tokenizer.model import SDAT
from tests.tiny import SDAT_CFG

B = 3


def tiny(**kw) -> PolicyConfig:
    ctx = kw.pop("context", ContextConfig(image_size=(32, 32), patch=8, vision_width=16, state_dim=5, max_text_len=24))
    return PolicyConfig(
        context=ctx, width=32, depth=2, num_heads=3, head_dim=8, mlp_dim=48, codebook_size=32, code_dim=8, **kw
    )


def observation(cfg: PolicyConfig, seed=0):
    rng = np.random.default_rng(seed)
    ctx = cfg.context
    obs = {}
    if ctx.vision != "none":
        obs["images"] = {c: rng.integers(0, 256, (B,) + ctx.image_size + (3,), dtype=np.uint8) for c in ctx.cameras}
        # one missing wrist view: its tokens must be hidden from every query
        obs["image_masks"] = {c: np.array([True, c != "wrist", True]) for c in ctx.cameras}
    if ctx.state_dim:
        obs["state"] = rng.normal(size=(B, ctx.state_dim)).astype(np.float32)
    if ctx.text != "none":
        obs["text_ids"], obs["text_mask"] = encode_texts(["pick up the red bowl", "go", ""], ctx.max_text_len)
    return jax.tree.map(jnp.asarray, obs)


def randomized(params, scale=0.05, seed=0):
    """Zero-initialised pieces (FiLM/AdaLN modulation, learned start token) made non-zero, so the
    tests exercise them."""
    leaves, treedef = jax.tree_util.tree_flatten_with_path(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    out = []
    for (path, x), k in zip(leaves, keys):
        name = jax.tree_util.keystr(path)
        out.append(
            x + scale * jax.random.normal(k, x.shape)
            if ("modulation" in name or "start_embedding" in name or "bias" in name)
            else x
        )
    return jax.tree_util.tree_unflatten(treedef, out)


@pytest.fixture(scope="module")
def tok_params():
    return jax.jit(SDAT(SDAT_CFG).init)(jax.random.PRNGKey(0), jnp.zeros((1, 8, 7)))["params"]


def setup(cfg, tok_params):
    pp = randomized(init_policy_params(cfg, jax.random.PRNGKey(1)))
    return MintPolicy(cfg), SDAT(SDAT_CFG), {"policy": pp, "tokenizer": tok_params}


VARIANTS = {
    "film": {},
    "adaln": {"conditioning": "adaln"},
    # no conditioning, the learned start token and the codebook intent (MINT-4B's choices), no language
    "none_learned_zero": {
        "conditioning": "none",
        "start_token": "learned",
        "intent": "codebook",
        "context": ContextConfig(image_size=(32, 32), patch=8, vision_width=16, state_dim=5, text="none"),
    },
    "state_only": {"context": ContextConfig(vision="none", text="none", state_dim=5)},
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_cached_decode_equals_full_pass(variant, tok_params):
    cfg = tiny(**VARIANTS[variant])
    policy, sdat, params = setup(cfg, tok_params)
    obs = observation(cfg)
    out = decode.generate_fn(policy, sdat, decode.SamplingConfig())(params, obs, jax.random.PRNGKey(2))
    assert [i.shape for i in out["idx"]] == [(B, n) for n in cfg.scales]
    assert out["actions"].shape == (B, 8, 7)
    # teacher forcing with the generated tokens = the autoregressive inputs the decode loop built
    tf_in = sdat.apply({"params": tok_params}, out["idx"], method=SDAT.teacher_forcing_inputs)
    np.testing.assert_allclose(np.asarray(out["next_inputs"]), np.asarray(tf_in), rtol=1e-6, atol=1e-7)
    logits, hidden = jax.jit(policy.apply)({"params": params["policy"]}, obs, tf_in)
    cached = jnp.concatenate(out["logits"], axis=1)
    scale = float(jnp.abs(logits).max())
    assert scale > 1e-3
    np.testing.assert_allclose(np.asarray(cached), np.asarray(logits), atol=2e-6 * max(scale, 1.0), rtol=0)
    # the intent: E[s1] (codebook) or the scale-1 hidden state
    dim = cfg.code_dim if cfg.intent == "codebook" else cfg.width
    assert out["intent"].shape == (B, dim)
    if cfg.intent == "hidden":
        np.testing.assert_allclose(np.asarray(out["intent"]), np.asarray(hidden[:, : cfg.scales[0]].mean(1)), atol=1e-5)
    conf = np.asarray(out["confidence"])
    assert ((conf >= 0) & (conf <= 1)).all()


def test_trimmed_text_padding_decodes_the_same(tok_params):
    """The evaluator's trim of the language padding past the longest prompt (`trim_text_padding`) changes no
    logit beyond float summation order, and keeps the columns a prompt uses."""
    cfg = tiny()
    policy, sdat, params = setup(cfg, tok_params)
    obs = dict(observation(cfg))
    obs["text_ids"], obs["text_mask"] = map(jnp.asarray, encode_texts(["pick it", "go", ""], cfg.context.max_text_len))
    ids, mask = trim_text_padding(obs["text_ids"], obs["text_mask"])
    used = int(np.asarray(obs["text_mask"]).sum(1).max())
    assert ids.shape[1] == -(-used // 8) * 8 < cfg.context.max_text_len and mask[:, :used].any(0).all()
    g = decode.generate_fn(policy, sdat, decode.GREEDY)
    a = g(params, obs, jax.random.PRNGKey(0))
    b = g(params, {**obs, "text_ids": jnp.asarray(ids), "text_mask": jnp.asarray(mask)}, jax.random.PRNGKey(0))
    for la, lb in zip(a["logits"], b["logits"]):
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), atol=1e-5)
    assert all((np.asarray(x) == np.asarray(y)).all() for x, y in zip(a["idx"], b["idx"]))
    none = trim_text_padding(np.zeros((2, 24), np.int32), np.zeros((2, 24), bool))
    assert none[0].shape == (2, 8)  # no prompt at all: one block kept (a zero-length axis would not compile)


def test_unrolled_layers_compute_the_same(tok_params):
    """`layer_unroll` (no layer loop, for GPU inference) keeps the parameter tree and the decoded tokens."""
    cfg = tiny().replace(depth=3)
    policy, sdat, params = setup(cfg, tok_params)
    unrolled = MintPolicy(cfg.replace(layer_unroll=3))
    obs = observation(cfg)
    x = jnp.zeros((B, cfg.num_action_tokens - cfg.scales[0], cfg.code_dim))
    shapes = jax.tree.map(jnp.shape, jax.eval_shape(unrolled.init, jax.random.PRNGKey(0), obs, x)["params"])
    assert shapes == jax.tree.map(jnp.shape, params["policy"])
    a = decode.generate_fn(policy, sdat, decode.GREEDY)(params, obs, jax.random.PRNGKey(0))
    b = decode.generate_fn(unrolled, sdat, decode.GREEDY)(params, obs, jax.random.PRNGKey(0))
    for la, lb in zip(a["logits"], b["logits"]):
        assert float(jnp.abs(la).max()) > 1e-3
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), atol=1e-5)
    assert all((np.asarray(x) == np.asarray(y)).all() for x, y in zip(a["idx"], b["idx"]))
    with pytest.raises(ConfigError, match="layer_unroll"):
        cfg.replace(layer_unroll=0)


def test_context_padding_is_invisible(tok_params):
    """A missing camera's pixels and padded text ids do not change anything."""
    cfg = tiny()
    policy, sdat, params = setup(cfg, tok_params)
    obs = observation(cfg)
    obs2 = dict(obs)
    obs2["images"] = {**obs["images"], "wrist": obs["images"]["wrist"].at[1].set(0)}
    ids = np.asarray(obs["text_ids"]).copy()
    ids[~np.asarray(obs["text_mask"])] = 77
    obs2["text_ids"] = jnp.asarray(ids)
    g = decode.generate_fn(policy, sdat, decode.GREEDY)
    a, b = g(params, obs, jax.random.PRNGKey(0)), g(params, obs2, jax.random.PRNGKey(0))
    np.testing.assert_allclose(np.asarray(a["logits"][2][1]), np.asarray(b["logits"][2][1]), atol=1e-5)
    # ...but a visible view does matter
    obs3 = dict(obs)
    obs3["images"] = {**obs["images"], "primary": obs["images"]["primary"].at[1].set(0)}
    c = g(params, obs3, jax.random.PRNGKey(0))
    assert float(jnp.abs(c["logits"][0][1] - a["logits"][0][1]).max()) > 1e-4


def test_forced_tokens(tok_params):
    cfg = tiny()
    policy, sdat, params = setup(cfg, tok_params)
    obs = observation(cfg)
    g = decode.generate_fn(policy, sdat, decode.GREEDY)
    free = g(params, obs, jax.random.PRNGKey(0))
    s1 = np.asarray(free["idx"][0])
    forced1 = (s1 + 5) % cfg.codebook_size
    forced1[2] = -1  # example 2 is not injected
    out = g(params, obs, jax.random.PRNGKey(0), [jnp.asarray(forced1)])
    got = np.asarray(out["idx"][0])
    np.testing.assert_array_equal(got[:2], forced1[:2])
    np.testing.assert_array_equal(got[2], s1[2])
    # a forced intent changes the chunk of the injected examples, not the free one
    d = np.abs(np.asarray(out["actions"]) - np.asarray(free["actions"])).reshape(B, -1).max(1)
    assert d[0] > 1e-4 and d[1] > 1e-4
    np.testing.assert_allclose(np.asarray(out["actions"])[2], np.asarray(free["actions"])[2], atol=1e-6)
    # forcing every scale reproduces the tokens exactly, and the decode = SDAT's decode of them
    all_forced = [jnp.asarray(np.asarray(i)) for i in free["idx"]]
    again = g(params, obs, jax.random.PRNGKey(3), all_forced)
    for a, b in zip(again["idx"], free["idx"]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    raw = sdat.apply({"params": tok_params}, free["idx"], method=SDAT.decode_indices)
    np.testing.assert_allclose(np.asarray(again["raw"]), np.asarray(raw), atol=1e-5)
    with pytest.raises(ConfigError, match="scale 1"):
        g(params, obs, jax.random.PRNGKey(0), [jnp.zeros((B, 2), jnp.int32)])


def test_sampling_and_best_of_n(tok_params):
    cfg = tiny()
    policy, sdat, params = setup(cfg, tok_params)
    obs = observation(cfg)
    greedy = decode.generate_fn(policy, sdat, decode.GREEDY)(params, obs, jax.random.PRNGKey(0))
    # greedy candidates are all the same: best-of-4 = greedy
    bon = decode.generate_fn(policy, sdat, dataclasses.replace(decode.GREEDY, best_of=4))(
        params, obs, jax.random.PRNGKey(0)
    )
    for a, b in zip(bon["idx"], greedy["idx"]):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert bon["best_of_index"].shape == (B,)
    # sampled candidates: the kept one is the most confident of those drawn
    s = decode.SamplingConfig(method="temperature", temperature=3.0, best_of=6)
    out = decode.generate_fn(policy, sdat, s)(params, obs, jax.random.PRNGKey(1))
    one = decode.SamplingConfig(method="temperature", temperature=3.0)
    confs = [
        np.asarray(decode.generate_fn(policy, sdat, one)(params, obs, k)["confidence"])
        for k in jax.random.split(jax.random.PRNGKey(9), 6)
    ]
    assert np.asarray(out["confidence"]).shape == (B,)
    assert (np.asarray(out["confidence"]) >= np.min(confs, axis=0) - 1e-6).all()
    # different keys give different samples at a high temperature
    a = decode.generate_fn(policy, sdat, one)(params, obs, jax.random.PRNGKey(1))
    b = decode.generate_fn(policy, sdat, one)(params, obs, jax.random.PRNGKey(2))
    assert any((np.asarray(x) != np.asarray(y)).any() for x, y in zip(a["idx"], b["idx"]))


def test_parameter_tree_and_stack(tok_params):
    cfg = tiny()
    p = init_policy_params(cfg, jax.random.PRNGKey(0))
    blk = p["transformer"]["layers"]["block"]
    assert blk["attn"]["qkv_einsum"].shape == (cfg.depth, 3, cfg.width, cfg.num_heads, cfg.head_dim)
    assert blk["mlp"]["gating_einsum"].shape == (cfg.depth, 2, cfg.width, cfg.mlp_dim)
    # FiLM / AdaLN modulations start at zero: every block starts as plain pre-norm
    assert float(jnp.abs(blk["modulation"]["kernel"]).max()) == 0.0
    assert p["level_embedding"].shape == (cfg.num_scales + 1, cfg.width)
    assert p["action_position_embedding"].shape == (cfg.num_action_tokens, cfg.width)


def test_mint30m_size():
    """The MINT-30M preset's transformer matches the paper's table (shapes only, via eval_shape)."""
    from mint_jax.configs.policy import mint30m_libero

    cfg = mint30m_libero().policy
    shapes = jax.eval_shape(lambda k: init_policy_params(cfg, k, load_pretrained=False), jax.random.PRNGKey(0))
    blk = shapes["transformer"]["layers"]["block"]
    assert blk["attn"]["qkv_einsum"].shape == (8, 3, 256, 12, 32)
    assert blk["mlp"]["linear"].shape == (8, 1024, 256)
    n = sum(int(np.prod(x.shape)) for x in jax.tree.leaves(shapes))
    assert 10e6 < n < 40e6, n


def test_bad_observations():
    cfg = tiny()
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    ok = dict(images={"primary": img, "wrist": img}, state=np.zeros(5), prompt="go")
    obs = make_observation(cfg, **ok)
    assert obs["images"]["primary"].shape == (1, 32, 32, 3) and obs["text_ids"].shape == (1, 24)
    with pytest.raises(ObservationError, match="camera 'wrist'"):
        make_observation(cfg, **{**ok, "images": {"primary": img}})
    with pytest.raises(ObservationError, match=r"images\['primary'\] has shape \(1, 16, 16, 3\)"):
        make_observation(cfg, **{**ok, "images": {"primary": img[:16, :16], "wrist": img}})
    with pytest.raises(PromptTooLongError, match="max_text_len=24"):
        make_observation(cfg, **{**ok, "prompt": "x" * 25})
    with pytest.raises(ObservationError, match="state has shape"):
        make_observation(cfg, **{**ok, "state": np.zeros(9)})
    with pytest.raises(ObservationError, match="no prompt"):
        make_observation(cfg, **{**ok, "prompt": None})


def test_tokenizer_mismatch_names_fields():
    with pytest.raises(ConfigError, match=r"codebook_size: policy 64 vs tokenizer 32.*code_dim"):
        check_tokenizer(tiny().replace(codebook_size=64, code_dim=4), SDAT_CFG)
    with pytest.raises(ConfigError, match="horizon: data 16 vs tokenizer 8"):
        check_tokenizer(tiny(), SDAT_CFG, horizon=16)


def test_config_round_trip_and_errors():
    cfg = tiny(conditioning="adaln")
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="conditioning"):
        tiny(conditioning="cross")
    with pytest.raises(ConfigError, match="multiple of patch"):
        ContextConfig(image_size=(30, 32), patch=8)
    assert dummy_observation(cfg)["text_ids"].shape == (1, 24)


def test_policy_presets_are_valid():
    from mint_jax.configs.policy import PRESETS, get_preset

    for name in PRESETS:
        cfg = get_preset(name)
        assert cfg.name == name and cfg.policy.codebook_size in (32, 64, 128, 256, 512, 1024)
        if cfg.policy.context.vision != "none":
            assert tuple(cfg.data.image_size) == tuple(cfg.policy.context.image_size)
        else:  # the sim presets: state + language, no cameras loaded (MJX 16-D, MetaWorld 39-D)
            assert cfg.data.cameras == () and cfg.policy.context.state_dim == (39 if "metaworld" in name else 16)
    with pytest.raises(ConfigError, match="unknown policy preset"):
        get_preset("mint30m_nope")
