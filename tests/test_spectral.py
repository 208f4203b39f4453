"""spectral.py: orthonormal DCT (vs scipy), Parseval, band masks, torch-`area` / `linear` resampling."""

import numpy as np
import pytest
import scipy.fft

from mint_jax import spectral


@pytest.mark.parametrize("n", [1, 4, 16, 32])
def test_dct_matches_scipy_and_is_orthonormal(n):
    d = spectral.dct_matrix(n, np.float64)
    np.testing.assert_allclose(d, scipy.fft.dct(np.eye(n), axis=0, norm="ortho"), atol=1e-12)
    np.testing.assert_allclose(
        spectral.idct_matrix(n, np.float64), scipy.fft.idct(np.eye(n), axis=0, norm="ortho"), atol=1e-12
    )
    np.testing.assert_allclose(d @ d.T, np.eye(n), atol=1e-12)
    x = np.random.default_rng(n).normal(size=(n, 5))
    # Parseval: MSE on coefficients == MSE in time
    np.testing.assert_allclose(np.mean((d @ x) ** 2), np.mean(x**2), rtol=1e-12)


def test_dct_matches_the_reference_trainer_matrix():
    """The fixture's `dct_matrix` is the released trainer's (built in float32)."""
    from tests.fixtures import fixture_path

    io = np.load(fixture_path("sdat_reference", "released_io.npz"))
    np.testing.assert_allclose(spectral.dct_matrix(16), io["dct_matrix"], atol=1e-6)


def test_band_masks():
    m = spectral.band_masks(16, spectral.octave_edges(16))
    assert spectral.octave_edges(16) == (0, 1, 2, 4, 8, 16)
    assert m.shape == (5, 16) and m.sum() == 16 and np.all(m.sum(0) == 1)
    np.testing.assert_array_equal(m[2], (np.arange(16) >= 2) & (np.arange(16) < 4))
    with pytest.raises(ValueError):
        spectral.band_masks(16, (0, 4, 4, 16))
    np.testing.assert_array_equal(spectral.lowpass_mask(8, 3), [1, 1, 1, 0, 0, 0, 0, 0])


# Goldens for torch.nn.functional.interpolate(mode="area") = adaptive average pooling, written out
# by hand: output i averages input bins [floor(i * n_in / n_out), ceil((i + 1) * n_in / n_out)).
def _bins(n_out, n_in, bins):
    m = np.zeros((n_out, n_in))
    for i, (a, b) in enumerate(bins):
        m[i, a:b] = 1.0 / (b - a)
    return m


AREA = {
    (1, 4): _bins(1, 4, [(0, 4)]),
    (2, 4): _bins(2, 4, [(0, 2), (2, 4)]),
    (3, 4): _bins(3, 4, [(0, 2), (1, 3), (2, 4)]),
    (3, 8): _bins(3, 8, [(0, 3), (2, 6), (5, 8)]),
    (4, 4): np.eye(4),
}


@pytest.mark.parametrize("sizes", list(AREA))
def test_area_matches_adaptive_average_pooling(sizes):
    np.testing.assert_allclose(spectral.area_matrix(*sizes, np.float64), AREA[sizes], atol=1e-12)


def test_linear_matches_align_corners_false():
    # 1 -> 4: constant
    np.testing.assert_allclose(spectral.linear_matrix(4, 1, np.float64), np.ones((4, 1)))
    # 2 -> 4: src = (i + 0.5) / 2 - 0.5 = [-0.25 -> 0, 0.25, 0.75, 1.25]
    want = np.array([[1, 0], [0.75, 0.25], [0.25, 0.75], [0, 1]])
    np.testing.assert_allclose(spectral.linear_matrix(4, 2, np.float64), want, atol=1e-12)
    # 3 -> 4: src = (i + 0.5) * 0.75 - 0.5 = [-0.125 -> 0, 0.625, 1.375, 2.125]
    want = np.array([[1, 0, 0], [0.375, 0.625, 0], [0, 0.625, 0.375], [0, 0, 1]])
    np.testing.assert_allclose(spectral.linear_matrix(4, 3, np.float64), want, atol=1e-12)
    np.testing.assert_allclose(spectral.linear_matrix(4, 4, np.float64), np.eye(4))
    # rows sum to one (interpolation preserves constants)
    np.testing.assert_allclose(spectral.linear_matrix(16, 5).sum(1), 1.0, rtol=1e-6)


def test_jax_image_resize_is_not_area():
    """Why the matrices exist: jax.image.resize's downsampling differs from torch 'area'."""
    import jax
    import jax.numpy as jnp

    x = jnp.arange(4.0)[None, :, None]
    ours = spectral.apply_time(spectral.area_matrix(3, 4), x, axis=1)
    theirs = jax.image.resize(x, (1, 3, 1), method="linear")
    assert not np.allclose(np.asarray(ours), np.asarray(theirs))
    np.testing.assert_allclose(np.asarray(ours)[0, :, 0], [0.5, 1.5, 2.5], atol=1e-6)


def test_reference_goldens():
    """Golden values produced by running torch's F.interpolate (REFERENCE-policy.md §5.12)."""
    lin = lambda x, n: spectral.linear_matrix(n, len(x), np.float64) @ np.asarray(x, np.float64)  # noqa: E731
    area = lambda x, n: spectral.area_matrix(n, len(x), np.float64) @ np.asarray(x, np.float64)  # noqa: E731
    np.testing.assert_allclose(lin([1, 3], 4), [1, 1.5, 2.5, 3])
    np.testing.assert_allclose(lin([2], 4), [2, 2, 2, 2])
    np.testing.assert_allclose(area([1, 2, 3, 5], 2), [1.5, 4])
    np.testing.assert_allclose(area([1, 2, 3, 5], 1), [2.75])
    np.testing.assert_allclose(
        area(np.arange(16), 13), [0.5, 1.5, 2.5, 3.5, 5, 6.5, 7.5, 8.5, 10, 11.5, 12.5, 13.5, 14.5]
    )


def test_phi_selection_goldens():
    """Which phi each scale uses: K = 3 non-shared -> phi_k; 4 partially shared phis over 10 scales
    (VAR) -> [0, 0, 1, 1, 1, 2, 2, 3, 3, 3]."""
    from mint_jax.tokenizer.config import ActionLayout, SDATConfig

    assert [SDATConfig().phi_index(k) for k in range(3)] == [0, 1, 2]
    var = SDATConfig(
        horizon=16,
        ch_mult=(8,),
        ch=8,
        scales=(1, 2, 3, 4, 5, 6, 8, 10, 13, 16),
        share_quant_resi=4,
        patchwise=False,
        layout=ActionLayout(groups=(("all", tuple(range(7))),), grippers=()),
    )
    assert [var.phi_index(k) for k in range(10)] == [0, 0, 1, 1, 1, 2, 2, 3, 3, 3]
