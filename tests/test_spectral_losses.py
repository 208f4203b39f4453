"""Each of SDAT's spectral reconstruction objectives (`tokenizer/losses.py: spectral_term`, the issue-28 ablation's
'objective' axis) against an independent computation: scipy's orthonormal DCT-II in float64 and the formula
written out by hand. Also Parseval, why the reference's 'mse' form equals the time-domain MSE."""

import numpy as np
import pytest
import scipy.fft

from mint_jax.errors import ConfigError
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.losses import band_sizes, spectral_term

H = 16
RNG = np.random.default_rng(3)


def _cfg(**kw) -> SDATConfig:
    return SDATConfig(horizon=H, scales=(1, 2, 4), **kw)


def _data(cfg):
    """A partial reconstruction (B, H, O) and actions (B, H, 7), the gripper a binary column."""
    x = RNG.normal(size=(3, H, cfg.layout.output_dim)).astype(np.float32)
    a = RNG.normal(size=(3, H, cfg.action_dim)).astype(np.float32)
    a[..., 6] = np.where(a[..., 6] > 0, 1.0, 0.0)
    return x, a


def _coefficients(cfg, x, a):
    """scipy's DCT-II (norm='ortho') over time of the continuous channels, float64."""
    cont = list(cfg.layout.continuous_dims)
    fx = scipy.fft.dct(x[..., : len(cont)].astype(np.float64), type=2, norm="ortho", axis=1)
    fa = scipy.fft.dct(a[..., cont].astype(np.float64), type=2, norm="ortho", axis=1)
    return fx, fa


@pytest.mark.parametrize("gamma", [1.0, 2.0])
def test_every_form_matches_an_independent_computation(gamma):
    for kind in ("mse", "l1", "weighted", "band"):
        cfg = _cfg(spectral_loss=kind, spectral_gamma=gamma)
        x, a = _data(cfg)
        fx, fa = _coefficients(cfg, x, a)
        for k in range(cfg.num_scales):
            if kind == "mse":
                want = np.mean((fx - fa) ** 2)
            elif kind == "l1":
                want = np.mean(np.abs(fx - fa))
            elif kind == "weighted":
                w = (1.0 + np.arange(H)) ** gamma
                want = np.mean((w / w.mean())[None, :, None] * (fx - fa) ** 2)
            else:  # band: the target's coefficients above the scale's m_k zeroed
                m = max(1, round(H * cfg.scales[k] / cfg.scales[-1]))
                low = (np.arange(H) < m)[None, :, None]
                want = np.mean((fx - low * fa) ** 2)
            got = float(spectral_term(cfg, x, a, k))
            np.testing.assert_allclose(got, want, rtol=2e-5, err_msg=f"{kind} scale {k + 1}")


def test_parseval_the_mse_form_is_the_time_domain_mse_and_the_others_are_not():
    cfg = _cfg()
    x, a = _data(cfg)
    cont = list(cfg.layout.continuous_dims)
    time_mse = np.mean((x[..., : len(cont)].astype(np.float64) - a[..., cont]) ** 2)
    np.testing.assert_allclose(float(spectral_term(cfg, x, a, 0)), time_mse, rtol=2e-5)
    for kind in ("l1", "weighted", "band"):
        assert abs(float(spectral_term(_cfg(spectral_loss=kind), x, a, 0)) - time_mse) > 1e-3 * time_mse, kind


def test_band_sizes_default_and_given():
    assert band_sizes(_cfg(spectral_loss="band")) == (4, 8, 16)  # H n_k / n_K
    assert band_sizes(_cfg(spectral_loss="band", band_sizes=(2, 5, 16))) == (2, 5, 16)
    # the last scale's band covering every frequency, 'band' is 'mse' there
    cfg = _cfg(spectral_loss="band")
    x, a = _data(cfg)
    np.testing.assert_allclose(float(spectral_term(cfg, x, a, 2)), float(spectral_term(_cfg(), x, a, 2)), rtol=1e-6)
    with pytest.raises(ConfigError, match="band_sizes"):
        _cfg(spectral_loss="band", band_sizes=(2, 5))
    with pytest.raises(ConfigError, match="spectral_loss must be one of"):
        _cfg(spectral_loss="huber")
