"""`paper` codebook mode: EMA update with Laplace smoothing, checked against a hand computation."""

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.tokenizer import ema
from mint_jax.tokenizer.config import SDATConfig

V, C = 6, 3


def _cfg(**kw):
    return SDATConfig(
        horizon=8,
        ch=24,
        ch_mult=(1, 2),
        codebook_size=V,
        code_dim=C,
        scales=(1, 2, 4),
        codebook_mode="paper",
        ema_decay=0.9,
        ema_eps=1e-3,
        dropout=0.0,
        **kw,
    )


def _out(rng):
    """A fake forward output: two scales of queries and their assignments."""
    u1 = rng.normal(size=(4, 1, C)).astype(np.float32)
    u2 = rng.normal(size=(4, 2, C)).astype(np.float32)
    i1 = np.array([[0], [0], [2], [5]], np.int32)
    i2 = np.array([[2, 2], [0, 1], [1, 1], [5, 0]], np.int32)
    return {"idx": [jnp.asarray(i1), jnp.asarray(i2)], "rest_down": [jnp.asarray(u1), jnp.asarray(u2)]}, (
        u1,
        u2,
        i1,
        i2,
    )


def test_ema_update_matches_hand_computation():
    cfg = _cfg()
    rng = np.random.default_rng(0)
    codebook = rng.normal(size=(V, C)).astype(np.float32)
    out, (u1, u2, i1, i2) = _out(rng)
    state = ema.init_state(cfg, codebook)
    new, st = ema.update(cfg, state, codebook, out)

    # by hand, in float64
    q = np.concatenate([u1.reshape(-1, C), u2.reshape(-1, C)]).astype(np.float64)
    a = np.concatenate([i1.ravel(), i2.ravel()])
    counts = np.array([(a == v).sum() for v in range(V)], np.float64)
    sums = np.stack([q[a == v].sum(0) if (a == v).any() else np.zeros(C) for v in range(V)])
    n = 0.9 * np.ones(V) + 0.1 * counts
    m = 0.9 * codebook.astype(np.float64) + 0.1 * sums
    tot = n.sum()
    want = m / ((n + 1e-3) / (tot + V * 1e-3) * tot)[:, None]

    np.testing.assert_allclose(np.asarray(st["cluster_size"]), n, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(st["embed_sum"]), m, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(new), want, rtol=1e-5, atol=1e-6)
    # code 3 and 4 were never assigned: they keep (almost exactly) their value
    np.testing.assert_allclose(np.asarray(new)[[3, 4]], codebook[[3, 4]], rtol=2e-3)
    # assigned codes moved towards the mean of their queries
    mean0 = q[a == 0].mean(0)
    assert np.linalg.norm(np.asarray(new)[0] - mean0) < np.linalg.norm(codebook[0] - mean0)


def test_statistics_are_summed_across_devices():
    """The update on two device shards (psum over an axis) equals the one on the whole batch."""
    cfg = _cfg()
    rng = np.random.default_rng(1)
    codebook = rng.normal(size=(V, C)).astype(np.float32)
    out, _ = _out(rng)
    state = ema.init_state(cfg, codebook)
    whole, _ = ema.update(cfg, state, codebook, out)
    shards = jax.tree_util.tree_map(lambda x: x.reshape(2, x.shape[0] // 2, *x.shape[1:]), out)
    per_dev, _ = jax.vmap(lambda o: ema.update(cfg, state, codebook, o, axis_name="devices"), axis_name="devices")(
        shards
    )
    np.testing.assert_allclose(np.asarray(per_dev[0]), np.asarray(whole), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(per_dev[1]), np.asarray(whole), rtol=1e-6, atol=1e-7)


def test_dead_code_restart_moves_unused_codes_onto_queries():
    cfg = _cfg(dead_code_threshold=0.95)  # after one step unused codes have N = 0.9 < 0.95
    rng = np.random.default_rng(2)
    codebook = rng.normal(size=(V, C)).astype(np.float32)
    out, (u1, u2, _, _) = _out(rng)
    new, st = ema.update(cfg, ema.init_state(cfg, codebook), codebook, out, rng=jax.random.PRNGKey(0))
    queries = np.concatenate([u1.reshape(-1, C), u2.reshape(-1, C)])
    for v in (3, 4):
        assert np.min(np.abs(queries - np.asarray(new)[v]).sum(1)) < 1e-6, v
        assert float(st["cluster_size"][v]) == 1.0
    assert np.all(np.asarray(st["cluster_size"])[[0, 1, 2, 5]] > 0.95)
