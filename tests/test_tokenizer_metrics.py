"""SDAT metrics: codebook stats, per-scale errors and band energies against hand computations;
batched `evaluate` against the pure pieces; the pictures are written as PNG files."""

import json
import math
import os

import jax
import numpy as np
import pytest

from mint_jax import spectral
from mint_jax.tokenizer import metrics
from mint_jax.tokenizer.api import TokenizerInputError
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.model import SDAT

H = 8


def _cfg(**kw):
    # ch*ch_mult must divide by the 3 patchwise branches and by the 8 GroupNorm groups
    return SDATConfig(
        horizon=H,
        ch=24,
        ch_mult=(1, 2),
        num_res_blocks=1,
        codebook_size=16,
        code_dim=8,
        scales=(1, 2, 4),
        dropout=0.0,
        **kw,
    )


def _raw(cfg, cont, grip_logits):
    """Raw decoder output from continuous values (B, H, 6) and gripper logits (B, H, 2)."""
    return np.concatenate([cont, grip_logits], axis=-1)


def _actions(rng, b):
    a = rng.normal(size=(b, H, 7))
    a[..., 6] = np.where(rng.random((b, H)) > 0.5, 1.0, -1.0)
    return a


def _perfect(cfg, a):
    """The raw output that decodes to `a` exactly (continuous copy, confident gripper logits)."""
    logits = np.stack([-a[..., 6], a[..., 6]], axis=-1)
    return _raw(cfg, a[..., :6], logits)


def _arr(x):
    return np.array(x, dtype=np.float64)  # None (undefined ratio) -> nan


def test_config_validates_and_covers_the_layout():
    cfg = _cfg()
    assert cfg.latent_len == 4 and cfg.layout.output_dim == 8
    assert metrics.dim_names(cfg)[0] == "pos[0]" and metrics.dim_names(cfg)[6] == "grip"


# ---------------------------------------------------------------------------- codebook
def test_codebook_stats_hand_computation():
    V = 4
    idx = [
        np.array([[0], [0], [0], [0]]),  # one code
        np.array([[0, 1], [1, 0], [2, 3], [3, 2]]),
    ]  # uniform over all 4
    s = metrics.codebook_stats(idx, V)
    assert s["used_codes"] == [1, 4] and s["usage"] == [0.25, 1.0]
    assert s["perplexity"][0] == pytest.approx(1.0)
    assert s["perplexity"][1] == pytest.approx(4.0)
    # pooled histogram: counts (6, 2, 2, 2) / 12
    p = np.array([6, 2, 2, 2]) / 12
    assert s["perplexity_all"] == pytest.approx(math.exp(-np.sum(p * np.log(p))))
    assert s["usage_all"] == 1.0 and s["used_codes_all"] == 4 and s["codebook_size"] == 4
    assert s["top_code_share"] == [1.0, 0.25] and s["top_code_share_all"] == 0.5

    s = metrics.codebook_stats([np.array([[1, 1, 1]]), np.array([[1, 3, 3, 3]])], V=8)
    assert s["usage"] == [1 / 8, 2 / 8] and s["usage_all"] == 2 / 8
    q = np.array([1, 3]) / 4
    assert s["perplexity"][1] == pytest.approx(math.exp(-np.sum(q * np.log(q))))
    with pytest.raises(ValueError):
        metrics.codebook_stats([np.array([[4]])], V=4)


# ---------------------------------------------------------------------------- errors
def test_scale_errors_match_numpy():
    cfg = _cfg()
    rng = np.random.default_rng(1)
    a = _actions(rng, 5)
    parts = [rng.normal(size=(5, H, 8)) for _ in range(3)]
    parts[2] = _perfect(cfg, a)
    out = metrics.scale_errors(cfg, parts, a)
    for k, x in enumerate(parts):
        e = x[..., :6] - a[..., :6]
        assert out["mse"][k] == pytest.approx(np.mean(e**2), rel=1e-12)
        assert out["l1"][k] == pytest.approx(np.mean(np.abs(e)), rel=1e-12)
        assert out["mse_per_group"]["pos"][k] == pytest.approx(np.mean(e[..., :3] ** 2), rel=1e-12)
        assert out["l1_per_group"]["rot"][k] == pytest.approx(np.mean(np.abs(e[..., 3:6])), rel=1e-12)
        pred = x[..., 7] > x[..., 6]
        assert out["gripper_acc"][k] == pytest.approx(np.mean(pred == (a[..., 6] > 0)))
    assert out["mse"][2] == 0.0 and out["gripper_acc"][2] == 1.0
    assert out["mse"][0] > 0.5  # random vs random


def test_explained_per_dim_flags_an_ignored_dim():
    # a reconstruction perfect on every dim but pos[1], which it leaves at the dim's mean: the pooled MSE
    # is small, the explained share of pos[1] is 0, a constant dim is None
    cfg = _cfg()
    rng = np.random.default_rng(3)
    a = _actions(rng, 6)
    a[..., 5] = 0.25
    x = _perfect(cfg, a)
    x[..., 1] = a[..., 1].mean()
    half = _perfect(cfg, a)
    half[..., 0] = 0.5 * (a[..., 0] + a[..., 0].mean())  # error (a - mean) / 2: explains 3/4
    out = metrics.scale_errors(cfg, [x, half, _perfect(cfg, a)], a)
    ex = out["explained_per_dim"]
    assert ex["pos[1]"][0] == pytest.approx(0.0, abs=1e-12) and ex["pos[0]"][0] == pytest.approx(1.0)
    assert ex["pos[0]"][1] == pytest.approx(0.75) and ex["pos[1]"][1] == pytest.approx(1.0)
    assert ex["rot[2]"] is None and all(v[2] == pytest.approx(1.0) for v in ex.values() if v is not None)
    # the batched evaluation accumulates the same sums
    both = metrics._error_finalize(
        cfg,
        metrics._add_sums(
            metrics._error_sums(cfg, [x[:3], half[:3], x[:3]], a[:3]),
            metrics._error_sums(cfg, [x[3:], half[3:], x[3:]], a[3:]),
        ),
    )
    assert both["explained_per_dim"]["pos[1]"][0] == pytest.approx(0.0, abs=1e-12)
    assert both["explained_per_dim"]["pos[0]"][1] == pytest.approx(0.75)


def test_scale_errors_uses_branch_order_and_threshold():
    # continuous groups listed out of dim order: raw channels follow the branch order
    from mint_jax.tokenizer.config import ActionLayout

    lay = ActionLayout(
        groups=(("rot", (3, 4, 5)), ("pos", (0, 1, 2))), grippers=(6,), gripper_threshold=0.5, gripper_values=(0.0, 1.0)
    )
    cfg = _cfg(layout=lay)
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3, H, 7))
    a[..., 6] = rng.random((3, H))
    raw = np.concatenate([a[..., 3:6], a[..., 0:3] + 1.0, np.stack([0.5 - a[..., 6], a[..., 6] - 0.5], -1)], -1)
    out = metrics.scale_errors(cfg, [raw] * 3, a)
    assert out["mse_per_group"]["rot"] == [0.0] * 3
    assert out["mse_per_group"]["pos"] == pytest.approx([1.0] * 3)
    assert out["mse"] == pytest.approx([0.5] * 3)
    assert out["gripper_acc"] == [1.0] * 3
    with pytest.raises(ValueError):
        metrics.scale_errors(cfg, [raw] * 2, a)


# ---------------------------------------------------------------------------- spectra
def test_band_energy_exact_and_zero_reconstruction():
    cfg = _cfg()
    rng = np.random.default_rng(3)
    a = _actions(rng, 6)
    zero = np.zeros((6, H, 8))
    out = metrics.band_energy(cfg, [zero, _perfect(cfg, a), _perfect(cfg, a)], a)
    nb = len(spectral.octave_edges(H)) - 1
    assert out["band_edges"] == [0, 1, 2, 4, 8]
    ex, inc = _arr(out["explained"]), _arr(out["explained_increment"])
    assert ex.shape == (3, nb)
    assert np.all(ex[0] == 0.0) and np.all(ex[1:] == 1.0)
    assert np.all(inc[0] == 0.0) and np.all(inc[1] == 1.0) and np.all(inc[2] == 0.0)
    # the whole contribution comes from scale 2; scale 1 and 3 add nothing
    share = _arr(out["contribution_share"])
    np.testing.assert_allclose(share, [[0.0] * nb, [1.0] * nb, [0.0] * nb], atol=1e-12)
    np.testing.assert_allclose(_arr(out["contribution_vs_target"])[1], 1.0, rtol=1e-12)
    assert out["explained_all"] == [0.0, 1.0, 1.0]
    assert sum(out["target_share"]) == pytest.approx(1.0)
    assert out["contribution_centroid"][0] is None  # scale 1 contributes no energy at all


def test_band_energy_single_dct_basis_and_low_pass_split():
    cfg = _cfg()
    D = spectral.dct_matrix(H, np.float64)
    f0 = 5  # in band [4, 8)
    a = np.zeros((2, H, 7))
    a[0, :, 1] = 3.0 * D[f0]
    a[1, :, 4] = -D[f0]
    a[..., 6] = 1.0
    out = metrics.band_energy(cfg, [np.zeros((2, H, 8))] * 3, a)
    np.testing.assert_allclose(out["target_share"], [0, 0, 0, 1], atol=1e-12)
    assert np.all(_arr(out["explained"]) == 0.0)
    # no target energy at all: every ratio is undefined (None), never a division by zero
    out0 = metrics.band_energy(cfg, [np.zeros((2, H, 8))] * 3, np.zeros((2, H, 7)))
    assert all(v is None for row in out0["explained"] for v in row) and out0["target_share"] == [None] * 4

    # a = low-pass part (DC + f=1) + high part; x1 = low part, x2 = x3 = a
    rng = np.random.default_rng(4)
    a = _actions(rng, 4)
    coef = np.einsum("ft,btc->bfc", D, a[..., :6])
    low = np.einsum("ft,bfc->btc", D, coef * (np.arange(H) < 2)[None, :, None])
    x1 = _raw(cfg, low, np.zeros((4, H, 2)))
    out = metrics.band_energy(cfg, [x1, _perfect(cfg, a), _perfect(cfg, a)], a)
    inc = _arr(out["explained_increment"])
    np.testing.assert_allclose(inc, [[1, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 0]], atol=1e-12)
    share = _arr(out["contribution_share"])
    np.testing.assert_allclose(share[:2], [[1, 1, 0, 0], [0, 0, 1, 1]], atol=1e-12)
    c = out["contribution_centroid"]
    assert c[0] < 1.0 < 2.0 <= c[1]  # scale 1 at frequencies {0, 1}, scale 2 at {2..7}
    # the band_energy channels are the continuous ones only: the gripper column is never used
    a2 = a.copy()
    a2[..., 6] *= -1.0
    assert metrics.band_energy(cfg, [x1, _perfect(cfg, a), _perfect(cfg, a)], a2)["explained"] == out["explained"]


def test_band_energy_custom_edges():
    cfg = _cfg()
    rng = np.random.default_rng(5)
    a = _actions(rng, 3)
    out = metrics.band_energy(cfg, [np.zeros((3, H, 8)), _perfect(cfg, a), _perfect(cfg, a)], a, edges=(0, 4, 8))
    assert out["band_labels"] == ["[0,4)", "[4,8)"] and _arr(out["explained"]).shape == (3, 2)
    with pytest.raises(ValueError):
        metrics.band_energy(cfg, [np.zeros((3, H, 8))] * 3, a, edges=(0, 4))


# ---------------------------------------------------------------------------- model + pictures
@pytest.fixture(scope="module")
def model():
    cfg = _cfg()
    rng = np.random.default_rng(6)
    a = _actions(rng, 7).astype(np.float32)
    # random parameters of the model's shapes (eval_shape traces without compiling an init):
    # kernels ~ N(0, 1/fan_in), norm scales 1, biases 0, codebook N(0, 1)
    shapes = jax.eval_shape(
        lambda k, x: SDAT(cfg).init(k, x, method=lambda m, y: m.decode_indices(m.encode(y))),
        jax.random.PRNGKey(0),
        a[:1],
    )["params"]
    prng = np.random.default_rng(7)

    def fill(path, leaf):
        name = jax.tree_util.keystr(path)
        if name.endswith("['bias']"):
            return np.zeros(leaf.shape, np.float32)
        if name.endswith("['scale']"):
            return np.ones(leaf.shape, np.float32)
        fan_in = int(np.prod(leaf.shape[:-1])) if "embedding" not in name else 1
        return (prng.normal(size=leaf.shape) / np.sqrt(fan_in)).astype(np.float32)

    params = jax.tree_util.tree_map_with_path(fill, shapes)
    return cfg, params, a


def test_evaluate_batched_matches_pure_pieces(model):
    cfg, params, a = model
    res = metrics.evaluate(params, cfg, a, batch_size=3)  # 3 + 3 + 1 (padded)
    json.dumps(res, allow_nan=False)
    assert res["num_chunks"] == 7 and res["scales"] == [1, 2, 4]
    K = cfg.num_scales
    for sec, keys in (
        ("codebook", ("usage", "perplexity", "used_codes", "top_code_share")),
        ("reconstruction", ("mse", "l1", "gripper_acc")),
        (
            "spectral",
            (
                "explained",
                "explained_increment",
                "contribution_share",
                "contribution_vs_target",
                "contribution_centroid",
                "explained_all",
            ),
        ),
    ):
        for key in keys:
            assert len(res[sec][key]) == K, (sec, key)
    for g in ("pos", "rot"):
        assert len(res["reconstruction"]["mse_per_group"][g]) == K
    assert _arr(res["spectral"]["explained"]).shape == (K, 4)

    # the same forward run by hand on the same batch shape, the ragged tail padded with zeros
    # (not evaluate's padding): the padding must not reach any metric
    fwd = metrics.encode_partials_fn(cfg)

    def padded(s):
        return np.concatenate([a[s : s + 3], np.zeros((3 - len(a[s : s + 3]), H, 7), np.float32)])

    outs = [jax.device_get(fwd(params, padded(s))) for s in (0, 3, 6)]
    idx = [np.concatenate([o[0][k] for o in outs])[:7] for k in range(K)]
    parts = [np.concatenate([o[1][k] for o in outs])[:7] for k in range(K)]
    assert all(i.shape == (7, n) for i, n in zip(idx, cfg.scales))
    assert metrics.codebook_stats(idx, cfg.codebook_size) == res["codebook"]
    ref_err = metrics.scale_errors(cfg, parts, a)
    ref_band = metrics.band_energy(cfg, parts, a)
    np.testing.assert_allclose(res["reconstruction"]["mse"], ref_err["mse"], rtol=1e-12)
    np.testing.assert_allclose(res["reconstruction"]["l1_per_group"]["rot"], ref_err["l1_per_group"]["rot"], rtol=1e-12)
    assert res["reconstruction"]["gripper_acc"] == ref_err["gripper_acc"]
    np.testing.assert_allclose(_arr(res["spectral"]["explained"]), _arr(ref_band["explained"]), rtol=1e-12)
    np.testing.assert_allclose(
        _arr(res["spectral"]["contribution_share"]), _arr(ref_band["contribution_share"]), rtol=1e-12
    )
    np.testing.assert_allclose(res["spectral"]["contribution_centroid"], ref_band["contribution_centroid"], rtol=1e-12)
    # a random-init tokenizer still reconstructs something: every number is finite
    assert all(v is not None for v in res["reconstruction"]["mse"] + res["spectral"]["explained_all"])
    with pytest.raises(TokenizerInputError):
        metrics.evaluate(params, cfg, a[:, :4])


def test_plots_write_png(model, tmp_path):
    cfg, params, a = model
    a = a[:3]  # the batch shape evaluate compiled
    idx, parts = jax.device_get(metrics.encode_partials_fn(cfg)(params, a))
    p1 = metrics.plot_reconstructions(tmp_path / "sub" / "recon.png", cfg, a, parts, n=3)
    res = {"spectral": metrics.band_energy(cfg, parts, a)}
    p2 = metrics.plot_band_energy(tmp_path / "bands.png", res)
    p3 = metrics.plot_band_energy(tmp_path / "bands_direct.png", res["spectral"])
    for p in (p1, p2, p3):
        assert os.path.getsize(p) > 1000
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    leftovers = [f for f in os.listdir(tmp_path) if f.endswith(".tmp")] + [
        f for f in os.listdir(tmp_path / "sub") if f.endswith(".tmp")
    ]
    assert leftovers == []


def test_reconstruction_figure_leaves_out_constant_dims(model, tmp_path):
    cfg, params, a = model
    a = np.array(a[:3])
    raw_c, dims_c = metrics._continuous_channels(cfg)
    names = metrics.dim_names(cfg)
    assert metrics.plotted_dims(cfg, a)[2] == []  # random actions: every dim varies
    a[:, :, dims_c[1]] = 0.25 + 1e-9 * np.arange(cfg.horizon)  # constant up to float noise, as rot in the sim tasks
    raw, dims, constant = metrics.plotted_dims(cfg, a)
    assert constant == [names[int(dims_c[1])]] and list(dims) == [d for i, d in enumerate(dims_c) if i != 1]
    assert list(raw) == [c for i, c in enumerate(raw_c) if i != 1]
    idx, parts = jax.device_get(metrics.encode_partials_fn(cfg)(params, a))
    assert os.path.getsize(metrics.plot_reconstructions(tmp_path / "r.png", cfg, a, parts, n=3)) > 1000
