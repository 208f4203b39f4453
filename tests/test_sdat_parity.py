"""Reference parity: converted released weights reproduce MINT's PyTorch tokenizer
(`../shared/fixtures/sdat_reference`, computed by the authors' code in fp32 on CPU).

Indices must be equal; forward arrays and losses within 1e-5 relative (max-abs error over max-abs
reference); gradients within 1e-4, and exactly zero where the reference's are.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.interop import sdat_torch as st
from mint_jax.tokenizer.losses import sdat_loss
from mint_jax.tokenizer.model import SDAT
from tests.fixtures import fixture_path

FWD_TOL, GRAD_TOL = 1e-5, 1e-4
K = 3


def rel(x, y) -> float:
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    assert x.shape == y.shape, (x.shape, y.shape)
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))


def japply(m, params, x, method):
    """`m.apply(..., method=method)` as one jitted program (op by op, the model takes tens of CPU seconds)."""
    return jax.jit(lambda p, x: m.apply({"params": p}, x, method=method))(params, x)


def nlc(x):
    """torch channels-first (B, C, L) -> ours (B, L, C)."""
    return np.asarray(x).transpose(0, 2, 1)


@pytest.fixture(scope="module")
def ref():
    d = fixture_path("sdat_reference")
    cfg = st.load_reference_config(d / "released_config.json")
    params = st.convert_state_dict(st.load_state_dict(d / "released_state_dict.npz"), cfg)
    io = dict(np.load(d / "released_io.npz"))
    return cfg, params, io


@pytest.fixture(scope="module")
def forward(ref):
    cfg, params, io = ref
    return jax.jit(SDAT(cfg).apply)({"params": params}, jnp.asarray(io["inputs"]))


# loss term compared -> our name; one jitted program gives every term's gradient (and the total loss's) at once:
# op by op, each gradient took 20-66 CPU-s.
TERMS = {"vq": "vq", "rec": "rec", "l2": "l2", "dct": "spectral", "total": "total"}


@pytest.fixture(scope="module")
def grads(ref):
    cfg, params, io = ref
    m, a = SDAT(cfg), jnp.asarray(io["inputs"])

    def losses(p):
        loss, t = sdat_loss(cfg, m.apply({"params": p}, a), a)
        return jnp.stack([loss] + [t[ours] for ours in TERMS.values()])

    jac = jax.jit(jax.jacrev(losses))(params)  # every leaf (1 + len(TERMS), ...)
    return {name: jax.tree.map(lambda g, i=i: g[i], jac) for i, name in enumerate(["loss", *TERMS])}


def test_config_is_the_released_one(ref):
    cfg, params, _ = ref
    assert cfg.scales == (1, 2, 4) and cfg.codebook_size == 512 and cfg.code_dim == 32
    assert cfg.distance == "cosine" and cfg.phi_count == 3 and [cfg.phi_index(k) for k in range(3)] == [0, 1, 2]
    assert sum(x.size for x in jax.tree_util.tree_leaves(params)) == 13_499_964


def test_indices_exact(ref, forward):
    _, _, io = ref
    for k in range(K):
        np.testing.assert_array_equal(np.asarray(forward["idx"][k]), io[f"idx_s{k + 1}"])
    np.testing.assert_array_equal(np.concatenate([np.asarray(i) for i in forward["idx"]], 1), io["idx_concat"])


def test_forward_intermediates(ref, forward):
    cfg, params, io = ref
    m, a = SDAT(cfg), jnp.asarray(io["inputs"])
    emb = japply(m, params, a, SDAT.embed)
    assert rel(emb, nlc(io["patchwise_embed_out"])) < FWD_TOL
    enc = japply(m, params, emb, lambda mod, e: mod.encoder(e))
    assert rel(enc, nlc(io["enc_out_before_quant_conv"])) < FWD_TOL
    assert rel(forward["f"], nlc(io["f_after_quant_conv"])) < FWD_TOL
    for k in range(K):
        assert rel(forward["rest_down"][k], io[f"rest_down_s{k + 1}"]) < FWD_TOL, k
        assert rel(forward["fhat"][k], nlc(io[f"fhat_s{k + 1}"])) < FWD_TOL, k
        assert rel(forward["xhat_k"][k], io[f"xhat_s{k + 1}"]) < FWD_TOL, k
    assert rel(forward["xhat"], io["xhat"]) < FWD_TOL


def test_decode_from_indices_and_teacher_forcing(ref):
    cfg, params, io = ref
    m = SDAT(cfg)
    idx = [jnp.asarray(io[f"idx_s{k + 1}"]) for k in range(K)]
    fh = japply(m, params, idx, SDAT.fhat_from_indices)
    assert rel(fh[-1], nlc(io["fhat_from_idx"])) < FWD_TOL
    assert rel(japply(m, params, idx, SDAT.decode_indices), io["xhat_from_idx"]) < FWD_TOL
    tf = japply(m, params, idx, SDAT.teacher_forcing_inputs)
    assert rel(tf, io["next_scale_input"]) < FWD_TOL
    parts = japply(m, params, idx, SDAT.partial_reconstructions)
    for k in range(K):
        assert rel(parts[k], io[f"xhat_s{k + 1}"]) < FWD_TOL, k


def test_loss_terms(ref, forward):
    cfg, _, io = ref
    _, t = sdat_loss(cfg, forward, jnp.asarray(io["inputs"]))
    pairs = {
        "vq": "loss_vq",
        "l1_pos": "loss_l1_pos",
        "l1_rot": "loss_l1_rot",
        "ce_grip": "loss_ce_grip",
        "rec": "loss_rec",
        "l2": "loss_l2",
        "spectral": "loss_dct",
        "total": "loss_total",
        "l1_cont": "loss_rec_l1_logged",
    }
    pairs.update({f"spectral_s{k + 1}": f"loss_dct_s{k + 1}" for k in range(K)})
    for ours, theirs in pairs.items():
        assert rel(t[ours], io[theirs]) < FWD_TOL, ours


@pytest.mark.parametrize("term", sorted(TERMS))
def test_gradients_and_reach(ref, grads, term):
    cfg, _, io = ref
    g = st.params_to_torch(grads[term], cfg)
    keys = [k for k in io if k.startswith(f"grad/{term}/")]
    assert len(keys) == 16
    for k in keys:
        name, want = k.split("/", 2)[2], io[k]
        if not np.any(want):
            assert not np.any(g[name]), f"{name}: reference gradient of {term} is exactly zero, ours is not"
        else:
            assert rel(g[name], want) < GRAD_TOL, (name, rel(g[name], want))


def test_codebook_gradient_only_on_used_rows(ref, grads):
    _, _, io = ref
    g = grads["loss"]
    rows = np.flatnonzero(np.abs(np.asarray(g["quantizer"]["embedding"])).sum(1))
    used = np.unique(np.concatenate([io[f"idx_s{k + 1}"].ravel() for k in range(K)]))
    np.testing.assert_array_equal(rows, used)


def test_policy_style_actions(ref):
    """Decoded raw output -> actions with grippers as -1/+1 (the policies' `action_from_idx`)."""
    from mint_jax.tokenizer.api import raw_to_actions

    cfg, params, io = ref
    acts = raw_to_actions(cfg, jnp.asarray(io["xhat_from_idx"]))
    assert rel(acts, io["action_from_idx"]) < FWD_TOL
    np.testing.assert_array_equal(np.asarray(acts)[..., 6], io["action_from_idx"][..., 6])


def test_activations_rows_0_to_3(ref):
    """Every encoder/decoder block's output (batch rows 0..3) -- locates a mismatch if one appears."""
    cfg, params, io = ref
    m, a = SDAT(cfg), jnp.asarray(io["inputs"][:4])
    run = jax.jit(lambda p, x: m.apply({"params": p}, x, capture_intermediates=True, mutable=["intermediates"]))
    _, state = run(params, a)
    inter = state["intermediates"]
    checked = 0
    for key in (k for k in io if k.startswith("act/")):
        name = key[4:]
        path = st.torch_key(tuple(name.split(".")) + ("kernel",), cfg).rsplit(".", 1)[0]
        node = inter
        for part in _our_path(name):
            node = node.get(part) if isinstance(node, dict) else None
            if node is None:
                break
        if node is None or "__call__" not in node:
            continue
        got = node["__call__"][0][:4]  # the decoder runs [final; partials] batched: rows 0..3 = final
        assert rel(got, nlc(io[key])) < FWD_TOL, (name, path)
        checked += 1
    assert checked >= 20, f"only {checked} activations compared"


def _our_path(torch_module: str) -> list[str]:
    """'encoder.down.0.block.1' -> ['encoder', 'down_0', 'block_1'] (inverse of the key folding)."""
    parts, out = torch_module.split("."), []
    for p in parts:
        if p.isdigit() and out and out[-1] != "mid":
            out[-1] = f"{out[-1]}_{p}"
        else:
            out.append(p)
    return out
