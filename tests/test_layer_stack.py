"""Per-layer weights for programs without layer loops (`models/layer_stack.py`): the split and its inverse, a
`Policy` without loops holding them and decoding exactly as the looped one, and the compiled program reading each
layer's own buffer (no stacked copy of the weights is rebuilt inside it)."""

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.models import layer_stack
from mint_jax.models.byte_text import encode_texts
from mint_jax.policy import decode
from mint_jax.policy.api import NO_LAYER_LOOP, Policy
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.policy.model import build_policy
from mint_jax.policy.weights import init_policy_params
from mint_jax.tokenizer.model import SDAT
from tests.tiny import SDAT_CFG

DEPTH, WIDTH, MLP = 3, 32, 48
CFG = PolicyConfig(
    context=ContextConfig(vision="none", state_dim=5, max_text_len=16),
    width=WIDTH,
    depth=DEPTH,
    num_heads=2,
    head_dim=16,
    mlp_dim=MLP,
    codebook_size=32,
    code_dim=8,
)


def _params():
    return init_policy_params(CFG, jax.random.PRNGKey(0))


def _observation():
    ids, mask = encode_texts(["push the cube", "lift"], CFG.context.max_text_len)
    state = np.random.default_rng(0).normal(size=(2, 5)).astype(np.float32)
    return {"state": jnp.asarray(state), "text_ids": jnp.asarray(ids), "text_mask": jnp.asarray(mask)}


def test_split_and_restack_are_inverse_and_touch_only_the_layer_stacks():
    params = _params()
    assert layer_stack.depth(params) == DEPTH
    split = layer_stack.split(params)
    assert layer_stack.is_split(split) and not layer_stack.is_split(params)
    stacked = jax.tree_util.tree_leaves_with_path(params)
    assert any("layers" in jax.tree_util.keystr(p) for p, _ in stacked)
    for path, x in stacked:
        node = split
        for k in path:
            node = node[k.key]
        if "'layers'" in jax.tree_util.keystr(path):
            assert isinstance(node, layer_stack.Layers) and len(node) == DEPTH, jax.tree_util.keystr(path)
            np.testing.assert_array_equal(np.asarray(node[1]), np.asarray(x[1]))
        else:
            assert node is x, jax.tree_util.keystr(path)
    back = layer_stack.restack(split)
    assert jax.tree.structure(back) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert layer_stack.split_if_unrolled(params, 1) is params  # a loop remains: nothing to gain
    assert layer_stack.split_if_unrolled(params, DEPTH - 1) is params
    assert layer_stack.is_split(layer_stack.split_if_unrolled(params, DEPTH))


def test_a_policy_without_layer_loops_holds_per_layer_weights_and_decodes_the_same():
    params = _params()
    tok = jax.jit(SDAT(SDAT_CFG).init)(jax.random.PRNGKey(1), jnp.zeros((1, 8, 7)))["params"]
    looped = Policy(params, tok, CFG, SDAT_CFG, layer_unroll=1)
    flat = Policy(params, tok, CFG, SDAT_CFG, layer_unroll=NO_LAYER_LOOP)
    assert not layer_stack.is_split(looped.params) and layer_stack.is_split(flat.params)
    obs, key = _observation(), jax.random.PRNGKey(3)
    a, b = looped.sample(obs, rng=key), flat.sample(obs, rng=key)
    for ia, ib in zip(a["idx"], b["idx"]):
        np.testing.assert_array_equal(ia, ib)
    np.testing.assert_allclose(a["actions"], b["actions"], atol=1e-5)


def test_the_unrolled_program_reads_each_layers_own_weights():
    """The stacked MLP output kernel (DEPTH, MLP, WIDTH) is a value of the compiled program given stacked weights (its
    slices are copies) and is absent given split ones (XLA folds slice(stack(w), i) to w_i)."""
    cfg = CFG.replace(layer_unroll=NO_LAYER_LOOP)
    policy, sdat = build_policy(cfg), SDAT(SDAT_CFG)
    params = _params()
    tok = jax.jit(sdat.init)(jax.random.PRNGKey(1), jnp.zeros((1, 8, 7)))["params"]
    fn = jax.jit(lambda p, o: decode.generate(policy, sdat, p, o, jax.random.PRNGKey(0))["actions"])
    stacked_shape = f"f32[{DEPTH},{MLP},{WIDTH}]"

    def hlo(p):
        return fn.lower({"policy": p, "tokenizer": tok}, _observation()).compile().as_text()

    assert stacked_shape in hlo(params)
    assert stacked_shape not in hlo(layer_stack.split(params))
