"""MINT-4B (PaliGemma prefix + Gemma action expert) at the π0.5 tiny fixture's sizes: cached scale-by-scale
decode == the masked joint pass, the cumsum mask, π0.5 init (bit-identical backbone, optional expert),
freezing, a few training steps, bad checkpoints."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.interop.openpi import OpenpiCheckpointError, load_params
from mint_jax.policy import decode, masks
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.policy.mint4b import Mint4BPolicy
from mint_jax.policy.model import build_policy
from mint_jax.policy.observation import make_observation
from mint_jax.policy.weights import init_from_openpi, init_policy_params
from mint_jax.tokenizer.model import SDAT
from mint_jax.train.policy import frozen_labels
from tests.fixtures import fixture_path
from tests.tiny import SDAT_CFG

CAMS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")


def cfg4b(**kw) -> PolicyConfig:
    ctx = ContextConfig(
        vision="paligemma",
        cameras=CAMS,
        image_size=(224, 224),
        patch=14,
        text="bytes",
        max_text_len=96,
        state_dim=8,
        prompt_format="pi05",
    )
    return PolicyConfig(
        context=ctx,
        backbone="paligemma",
        paligemma="dummy",
        expert="dummy",
        scales=(1, 2, 4),
        codebook_size=32,
        code_dim=8,
        intent="codebook",
        **kw,
    )


def observation(cfg, b=2, seed=0):
    rng = np.random.default_rng(seed)
    imgs = {c: rng.integers(0, 256, (b, 224, 224, 3), dtype=np.uint8) for c in CAMS}
    im_masks = {c: np.array([True, c != "right_wrist_0_rgb"] + [True] * (b - 2)) for c in CAMS}
    obs = make_observation(
        cfg,
        images=imgs,
        image_masks=im_masks,
        state=rng.uniform(-1, 1, (b, 8)),
        prompt=["pick up the black bowl", "open the drawer"][:b] + ["go"] * (b - 2),
    )
    return jax.tree.map(jnp.asarray, obs)


@pytest.fixture(scope="module")
def tok_params():
    return jax.jit(SDAT(SDAT_CFG).init)(jax.random.PRNGKey(0), jnp.zeros((1, 8, 7)))["params"]


@pytest.fixture(scope="module")
def fx():
    return fixture_path("openpi_pi05_tiny")


@pytest.mark.parametrize("adarms", [False, True])
def test_cached_decode_equals_joint_pass(tok_params, adarms):
    cfg = cfg4b(expert_adarms=adarms)
    policy = build_policy(cfg)
    assert isinstance(policy, Mint4BPolicy)
    p = init_policy_params(cfg, jax.random.PRNGKey(1))
    p = {**p, "sos": jax.random.normal(jax.random.PRNGKey(2), p["sos"].shape)}  # zero-init: make it matter
    if adarms:
        p["adarms_cond"] = jax.random.normal(jax.random.PRNGKey(3), p["adarms_cond"].shape)
    obs = observation(cfg)
    out = decode.generate_fn(policy, SDAT(SDAT_CFG), decode.GREEDY)(
        {"policy": p, "tokenizer": tok_params}, obs, jax.random.PRNGKey(0)
    )
    logits, _ = jax.jit(policy.apply)({"params": p}, obs, out["next_inputs"])
    cached = jnp.concatenate(out["logits"], axis=1)
    np.testing.assert_allclose(np.asarray(cached), np.asarray(logits), rtol=2e-4, atol=2e-4)
    np.testing.assert_array_equal(np.argmax(logits, -1), np.concatenate([np.asarray(i) for i in out["idx"]], 1))
    assert out["actions"].shape == (2, 8, 7) and np.isfinite(np.asarray(out["actions"])).all()
    # the intent is the codebook vector of s1 (4B)
    e = SDAT(SDAT_CFG).apply({"params": tok_params}, out["idx"][0], method=SDAT.codebook_vectors).mean(1)
    np.testing.assert_allclose(out["intent"], e, rtol=1e-6)


@pytest.mark.parametrize("kw", [{"layer_unroll": 4}, {"attention": "xla"}], ids=["unrolled", "xla_attention"])
def test_inference_variants_decode_the_same(tok_params, kw):
    """The GPU inference levers (no layer loops in SigLIP / Gemma; `jax.nn.dot_product_attention` for the
    Gemma attention) keep the parameter tree, the logits and the decoded tokens."""
    cfg = cfg4b()
    p = init_policy_params(cfg, jax.random.PRNGKey(1))
    p = {**p, "sos": jax.random.normal(jax.random.PRNGKey(2), p["sos"].shape)}
    variant = build_policy(cfg.replace(**kw))
    obs = observation(cfg)
    x = jnp.zeros((2, cfg.num_action_tokens - cfg.scales[0], cfg.code_dim))
    shapes = jax.tree.map(jnp.shape, jax.eval_shape(variant.init, jax.random.PRNGKey(0), obs, x)["params"])
    assert shapes == jax.tree.map(jnp.shape, p)
    full = {"policy": p, "tokenizer": tok_params}
    a = decode.generate_fn(build_policy(cfg), SDAT(SDAT_CFG), decode.GREEDY)(full, obs, jax.random.PRNGKey(0))
    b = decode.generate_fn(variant, SDAT(SDAT_CFG), decode.GREEDY)(full, obs, jax.random.PRNGKey(0))
    for la, lb in zip(a["logits"], b["logits"]):
        assert float(jnp.abs(la).max()) > 1e-3
        np.testing.assert_allclose(np.asarray(la), np.asarray(lb), rtol=2e-4, atol=2e-4)
    assert all((np.asarray(i) == np.asarray(j)).all() for i, j in zip(a["idx"], b["idx"]))


def test_forced_intent_changes_only_finer_scales(tok_params):
    cfg = cfg4b()
    policy, p = build_policy(cfg), init_policy_params(cfg, jax.random.PRNGKey(1))
    obs = observation(cfg)
    gen = decode.generate_fn(policy, SDAT(SDAT_CFG), decode.GREEDY)
    params = {"policy": p, "tokenizer": tok_params}
    free = gen(params, obs, jax.random.PRNGKey(0))
    forced = jnp.asarray([[(int(free["idx"][0][0, 0]) + 5) % 32], [-1]], jnp.int32)
    out = gen(params, obs, jax.random.PRNGKey(0), [forced])
    assert int(out["idx"][0][0, 0]) == int(forced[0, 0])
    np.testing.assert_array_equal(out["idx"][0][1], free["idx"][0][1])  # -1: generated as before
    for k in range(3):
        np.testing.assert_array_equal(out["idx"][k][1], free["idx"][k][1])


def test_openpi_cumsum_mask_is_ours():
    """REF's MINT-4B builds the mask with openpi's make_att_2d_masks: equal on every valid row."""
    valid = jnp.asarray([[True] * 5 + [False] * 2, [True] * 7])
    scales = (1, 2, 4)
    ours = masks.attention_mask(valid, scales)
    pad = jnp.concatenate([valid, jnp.ones((2, 7), bool)], axis=1)
    theirs = masks.make_att_2d_masks(pad, masks.att_masks(7, scales))
    rows = np.asarray(pad)
    np.testing.assert_array_equal(np.asarray(ours)[rows], np.asarray(theirs)[rows])


@pytest.mark.parametrize("layout", ["released", "training"])
def test_init_from_openpi_is_bit_identical(fx, layout):
    path = fx / ("pi05_tiny_base" if layout == "released" else "checkpoints/pi05_tiny_fixture/fixture/0")
    cfg = cfg4b()
    fresh = init_policy_params(cfg, jax.random.PRNGKey(1))
    p = init_from_openpi(fresh, path)
    src = load_params(path, subtree=("PaliGemma",), dtype=None)
    n_same = 0
    for kp, leaf in jax.tree_util.tree_flatten_with_path(p["PaliGemma"])[0]:
        keys = [k.key for k in kp]
        if keys[0] == "llm" and any(k.endswith("_1") for k in keys[1:]):
            continue  # the expert stays fresh (default, as the paper)
        ref = src
        for k in keys:
            ref = ref[k]
        assert leaf.dtype == ref.dtype and np.array_equal(leaf, ref), keys
        n_same += 1
    assert n_same == 23 + 9  # the SigLIP leaves + the expert-0 LLM leaves of the π0.5 tree
    # the fresh expert is untouched; sos / heads too
    np.testing.assert_array_equal(
        p["PaliGemma"]["llm"]["layers"]["mlp_1"]["linear"], fresh["PaliGemma"]["llm"]["layers"]["mlp_1"]["linear"]
    )
    np.testing.assert_array_equal(p["code_out_proj"]["kernel"], fresh["code_out_proj"]["kernel"])


def test_init_expert_from_openpi(fx):
    path = fx / "pi05_tiny_base"
    cfg = cfg4b(expert_adarms=True)
    p = init_from_openpi(init_policy_params(cfg, jax.random.PRNGKey(1)), path, expert=True)
    src = load_params(path, subtree=("PaliGemma",), dtype=None)
    np.testing.assert_array_equal(
        p["PaliGemma"]["llm"]["layers"]["pre_ffw_norm_1"]["Dense_0"]["kernel"],
        src["llm"]["layers"]["pre_ffw_norm_1"]["Dense_0"]["kernel"],
    )
    # a plain-RMSNorm expert cannot take π0.5's adaRMS expert: the error names the path
    with pytest.raises(OpenpiCheckpointError, match="no 'llm/final_norm_1/scale'"):
        init_from_openpi(init_policy_params(cfg4b(), jax.random.PRNGKey(1)), path, expert=True)


def test_bad_checkpoints(fx, tmp_path):
    path = fx / "pi05_tiny_base"
    p = init_policy_params(cfg4b(), jax.random.PRNGKey(1))
    bad = jax.tree.map(lambda x: x, p)
    bad["PaliGemma"]["img"]["embedding"]["kernel"] = np.zeros((14, 14, 3, 48), np.float32)
    with pytest.raises(
        OpenpiCheckpointError,
        match=r"PaliGemma/img/embedding/kernel has shape \(14, 14, 3, 32\) "
        r"in the checkpoint, the model needs \(14, 14, 3, 48\)",
    ):
        init_from_openpi(bad, path)
    with pytest.raises(OpenpiCheckpointError, match="no openpi 'params' item"):
        init_from_openpi(p, tmp_path)


def test_freeze_labels():
    p = jax.eval_shape(lambda: init_policy_params(cfg4b(), jax.random.PRNGKey(1), load_pretrained=False))
    flat = {
        "/".join(k.key for k in kp): v
        for kp, v in jax.tree_util.tree_flatten_with_path(frozen_labels(p, "backbone"))[0]
    }
    assert flat["PaliGemma/img/embedding/kernel"] and flat["PaliGemma/llm/embedder/input_embedding"]
    assert flat["PaliGemma/llm/layers/mlp/linear"] and flat["PaliGemma/llm/final_norm/scale"]
    assert not flat["PaliGemma/llm/layers/mlp_1/linear"] and not flat["PaliGemma/llm/final_norm_1/scale"]
    assert not flat["sos"] and not flat["code_out_proj/kernel"]
    vis = {
        "/".join(k.key for k in kp): v for kp, v in jax.tree_util.tree_flatten_with_path(frozen_labels(p, "vision"))[0]
    }
    assert vis["PaliGemma/img/embedding/kernel"] and not vis["PaliGemma/llm/layers/mlp/linear"]
    assert not any(jax.tree.leaves(frozen_labels(p, "none")))


def test_train_steps_reduce_loss(tok_params):
    """A few steps of the real train step (frozen SDAT inside, bf16 compute, frozen vision) on one batch."""
    from mint_jax.train.common import struct_of
    from mint_jax.train.config import OptimConfig
    from mint_jax.train.policy import make_train_step

    cfg = cfg4b(dtype="bfloat16", freeze="vision")
    optim = OptimConfig(lr=3e-3, schedule="constant", grad_clip=1.0, weight_decay=0.0, model_ema=0.0)
    params = init_policy_params(cfg, jax.random.PRNGKey(1))
    step = make_train_step(cfg, SDAT_CFG, optim, struct_of(params), False)
    from mint_jax.train.policy import _optimizer

    tx = _optimizer(optim, struct_of(params), cfg.freeze)
    state = {
        "step": jnp.zeros((), jnp.int32),
        "params": params,
        "opt_state": tx.init(params),
        "ema_params": params,
        "rng": jax.random.PRNGKey(0),
    }
    obs = observation(cfg)
    actions = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (2, 8, 7)), jnp.float32)
    losses = []
    for _ in range(6):
        state, m = step(state, tok_params, obs, actions, np.int32(6))
        losses.append(float(m["total"]))
    assert np.isfinite(losses).all() and losses[-1] < losses[0] * 0.7, losses
    np.testing.assert_array_equal(
        state["params"]["PaliGemma"]["img"]["embedding"]["kernel"], params["PaliGemma"]["img"]["embedding"]["kernel"]
    )  # frozen


def test_convert_openpi_cli(fx, tmp_path):
    """`mint convert openpi`: backbone leaves bit-identical, readable by load_params / --init-from-openpi,
    existing output refused, a non-openpi folder named."""
    import json

    from mint_jax.cli import main

    out = tmp_path / "m4b_init"
    args = [
        "convert",
        "openpi",
        "--checkpoint",
        str(fx / "checkpoints/pi05_tiny_fixture/fixture/0"),
        "--out",
        str(out),
        "--config",
        "mint4b_dummy",
    ]
    assert main(args) == 0
    got = load_params(out, dtype=None)
    src = load_params(fx / "pi05_tiny_base", dtype=None)["PaliGemma"]
    for kp, leaf in jax.tree_util.tree_flatten_with_path(src)[0]:
        keys = [k.key for k in kp]
        if keys[0] == "llm" and any(k.endswith("_1") for k in keys[1:]):
            continue  # the expert is fresh
        mine = got["PaliGemma"]
        for k in keys[:-1]:
            mine = mine[k]
        np.testing.assert_array_equal(mine[keys[-1]], leaf)
        assert mine[keys[-1]].dtype == leaf.dtype
    assert {"sos", "level_embedding", "code_in_proj", "code_out_proj"} <= set(got)
    meta = json.loads((out / "mint_config.json").read_text())
    assert meta["policy_config"]["backbone"] == "paligemma" and meta["params_from_checkpoint"] > 0
    assert (out / "assets").is_dir()
    assert main(args) == 2  # exists: refused with a one-line error
    assert (
        main(
            [
                "convert",
                "openpi",
                "--checkpoint",
                str(tmp_path),
                "--out",
                str(tmp_path / "x"),
                "--config",
                "mint4b_dummy",
            ]
        )
        == 2
    )
