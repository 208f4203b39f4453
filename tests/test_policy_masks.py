"""policy/masks.py: the golden hybrid mask of REFERENCE-policy §5.12, openpi cumsum form == level
form on valid rows, and cached decode-step rows == rows of the full mask."""

import jax
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.policy import masks

# §5.12: C=3 context tokens (the last padded), patch_nums (1, 2, 4); rows = queries, 1 = visible
_CTX = [1, 1, 0, 0, 0, 0, 0, 0, 0, 0]
_S1 = [1, 1, 0, 1, 0, 0, 0, 0, 0, 0]
_S2 = [1, 1, 0, 1, 1, 1, 0, 0, 0, 0]
_S3 = [1, 1, 0, 1, 1, 1, 1, 1, 1, 1]
GOLDEN = np.array([_CTX] * 3 + [_S1] + [_S2] * 2 + [_S3] * 4, bool)


def test_level_ids_and_patterns():
    np.testing.assert_array_equal(masks.level_ids(3, (1, 2, 4)), [0, 0, 0, 1, 2, 2, 3, 3, 3, 3])
    np.testing.assert_array_equal(masks.att_masks(3, (1, 2, 4)), [0, 0, 0, 1, 1, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(masks.att_masks(0, (2, 3)), [1, 0, 1, 0, 0])
    assert masks.scale_slices(3, (1, 2, 4)) == [slice(3, 4), slice(4, 6), slice(6, 10)]
    with pytest.raises(ConfigError):
        masks.level_ids(3, ())
    with pytest.raises(ConfigError):
        masks.att_masks(2, (1, 0))


def test_golden_mask():
    ctx = np.array([[True, True, False]])
    m = np.asarray(masks.attention_mask(ctx, (1, 2, 4)))
    assert m.shape == (1, 10, 10) and m.dtype == bool
    np.testing.assert_array_equal(m[0], GOLDEN)
    # the same under jit (context validity traced, scales static)
    mj = jax.jit(masks.attention_mask, static_argnums=1)(ctx, (1, 2, 4))
    np.testing.assert_array_equal(np.asarray(mj)[0], GOLDEN)


def test_golden_mask_cumsum_form_on_valid_rows():
    ctx = np.array([[True, True, False]])
    pad = np.concatenate([ctx, np.ones((1, 7), bool)], axis=1)
    m = np.asarray(masks.make_att_2d_masks(pad, masks.att_masks(3, (1, 2, 4))))[0]
    valid_rows = pad[0]
    np.testing.assert_array_equal(m[valid_rows], GOLDEN[valid_rows])
    assert not m[~valid_rows].any()  # openpi also blanks padded query rows


@pytest.mark.parametrize("scales", [(1, 2, 4), (1, 2, 3, 4, 8), (4,), (2, 2), (1, 1, 1)])
def test_cumsum_form_equals_level_form(scales):
    rng = np.random.default_rng(sum(scales) * 7 + len(scales))
    b, c = 6, 5
    ctx = rng.random((b, c)) < 0.6
    ctx[0] = True  # one fully valid row
    ctx[1] = False  # and one without any context
    t = c + sum(scales)
    lvl = masks.level_ids(c, scales)
    pad = np.concatenate([ctx, np.ones((b, sum(scales)), bool)], axis=1)
    level_form = np.asarray(masks.attention_mask(ctx, scales))
    cumsum_form = np.asarray(masks.make_att_2d_masks(pad, masks.att_masks(c, scales)))
    # per-batch (B, T) att_masks give the same as the shared (T,) pattern
    per_batch = np.asarray(masks.make_att_2d_masks(pad, np.tile(masks.att_masks(c, scales), (b, 1))))
    np.testing.assert_array_equal(per_batch, cumsum_form)
    # a literal loop over the definition
    want = np.zeros((b, t, t), bool)
    for bi in range(b):
        for i in range(t):
            for j in range(t):
                want[bi, i, j] = lvl[i] >= lvl[j] and pad[bi, j]
    np.testing.assert_array_equal(level_form, want)
    for bi in range(b):
        rows = pad[bi]
        np.testing.assert_array_equal(cumsum_form[bi][rows], level_form[bi][rows])


@pytest.mark.parametrize("scales", [(1, 2, 4), (1, 3, 5, 8)])
def test_decode_step_rows_match_full_mask(scales):
    rng = np.random.default_rng(1)
    b, c = 3, 4
    ctx = rng.random((b, c)) < 0.5
    full = np.asarray(masks.attention_mask(ctx, scales))
    for k, sl in enumerate(masks.scale_slices(c, scales), 1):
        s = c + sum(scales[:k])
        step = np.asarray(masks.decode_step_mask(ctx, scales, k))
        assert step.shape == (b, scales[k - 1], s)
        np.testing.assert_array_equal(step, full[:, sl, :s])
    with pytest.raises(ConfigError):
        masks.decode_step_mask(ctx, scales, 0)
    with pytest.raises(ConfigError):
        masks.decode_step_mask(ctx, scales, len(scales) + 1)
