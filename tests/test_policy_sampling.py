"""policy/sampling.py: greedy, temperature, top-k (REF MINT-Light), top-p nucleus, confidence,
best-of-N. Empirical frequencies over 20k draws in one vectorised call."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.errors import ConfigError
from mint_jax.policy import sampling

DRAWS = 20_000
LOGITS = np.array([2.0, 0.5, 1.5, -1.0, 1.0, 0.0, -2.0, 0.8], np.float32)  # V = 8


def _softmax(x):
    e = np.exp(x - x.max())
    return e / e.sum()


def _draw(method, seed=0, logits=LOGITS, **kw):
    tiled = jnp.broadcast_to(jnp.asarray(logits), (DRAWS, logits.shape[-1]))
    ids = np.asarray(sampling.sample_tokens(tiled, jax.random.key(seed), method=method, **kw))
    return np.bincount(ids, minlength=logits.shape[-1]) / DRAWS


def test_greedy_is_argmax():
    x = np.random.default_rng(0).normal(size=(3, 5, 17)).astype(np.float32)
    got = sampling.sample_tokens(x, None, method="greedy")
    assert got.shape == (3, 5) and got.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(got), x.argmax(-1))
    # top-k with k = 1 is greedy too (no key needed), whatever the key
    np.testing.assert_array_equal(np.asarray(sampling.sample_tokens(x, None, method="top_k", top_k=1)), x.argmax(-1))


def test_temperature_frequencies():
    for t in (1.0, 2.0):
        np.testing.assert_allclose(_draw("temperature", temperature=t), _softmax(LOGITS / t), atol=0.015)


def test_top_k_support_and_frequencies():
    k = 3
    freq = _draw("top_k", top_k=k)
    top = np.argsort(-LOGITS)[:k]
    outside = np.setdiff1d(np.arange(LOGITS.size), top)
    assert freq[outside].sum() == 0.0
    want = np.zeros_like(LOGITS)
    want[top] = _softmax(LOGITS[top])
    np.testing.assert_allclose(freq, want, atol=0.015)
    # with a temperature: the k-restricted softmax of logits / T
    freq_t = _draw("top_k", seed=1, top_k=k, temperature=0.5)
    want_t = np.zeros_like(LOGITS)
    want_t[top] = _softmax(LOGITS[top] / 0.5)
    np.testing.assert_allclose(freq_t, want_t, atol=0.015)


def test_top_k_keeps_ties_at_the_kth_value():
    x = np.array([3.0, 1.0, 1.0, 0.0], np.float32)  # k=2: the two 1.0s tie for 2nd place
    freq = _draw("top_k", logits=x, top_k=2)
    assert freq[3] == 0.0 and freq[1] > 0 and freq[2] > 0


def _nucleus(p_sorted_desc, p):
    keep, mass = [], 0.0
    for q in p_sorted_desc:
        if mass < p or not keep:
            keep.append(q)
        mass += q
    return len(keep)


def test_top_p_only_from_the_nucleus():
    probs = _softmax(LOGITS)
    order = np.argsort(-probs)
    for p in (0.5, 0.9):
        n = _nucleus(probs[order], p)
        assert 1 < n < LOGITS.size
        nucleus = order[:n]
        freq = _draw("top_p", top_p=p)
        assert freq[order[n:]].sum() == 0.0
        want = np.zeros_like(probs)
        want[nucleus] = probs[nucleus] / probs[nucleus].sum()
        np.testing.assert_allclose(freq, want, atol=0.015)
    # p <= 0 disables the filter; a tiny p keeps the top token only
    np.testing.assert_allclose(_draw("top_p", top_p=0.0), probs, atol=0.015)
    assert _draw("top_p", top_p=1e-4)[order[0]] == 1.0


def test_top_k_then_top_p():
    # k=4 leaves the 4 largest; the nucleus of 0.6 of that renormalised set is smaller still
    top4 = np.argsort(-LOGITS)[:4]
    p4 = _softmax(LOGITS[top4])
    n = _nucleus(p4, 0.6)
    assert n < 4
    freq = _draw("top_k_top_p", top_k=4, top_p=0.6)
    want = np.zeros_like(LOGITS)
    want[top4[:n]] = p4[:n] / p4[:n].sum()
    np.testing.assert_allclose(freq, want, atol=0.015)


def test_sampling_under_jit_with_traced_parameters():
    @jax.jit
    def f(logits, key, t, p):
        return sampling.sample_tokens(logits, key, method="top_p", temperature=t, top_p=p)

    x = jnp.broadcast_to(jnp.asarray(LOGITS), (DRAWS, LOGITS.size))
    ids = np.asarray(f(x, jax.random.key(3), 1.0, 0.5))
    order = np.argsort(-_softmax(LOGITS))
    n = _nucleus(_softmax(LOGITS)[order], 0.5)
    assert set(np.unique(ids)) <= set(order[:n].tolist())
    with pytest.raises(ConfigError):
        sampling.sample_tokens(x, jax.random.key(0), method="beam")
    with pytest.raises(ConfigError):
        sampling.sample_tokens(x, None, method="top_k", top_k=3)


def test_confidence_extremes_and_per_scale_mean():
    v = 512
    uniform = np.zeros((2, 7, v), np.float32)
    onehot = np.full((2, 7, v), -1e4, np.float32)
    onehot[..., 5] = 0.0
    np.testing.assert_allclose(np.asarray(sampling.confidence(uniform)), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(sampling.confidence(onehot)), 1.0, atol=1e-5)
    peaked = np.zeros((7, v), np.float32)
    peaked[:, 0] = 30.0
    assert float(sampling.confidence(peaked)) > 0.99

    # hand computation: scales (1, 2, 4), mean within scale then over scales
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 7, 6)).astype(np.float32) * 2
    p = np.exp(x - x.max(-1, keepdims=True))
    p /= p.sum(-1, keepdims=True)
    tok = 1 + (p * np.log(p)).sum(-1) / np.log(6)
    per_scale = np.stack([tok[:, :1].mean(-1), tok[:, 1:3].mean(-1), tok[:, 3:].mean(-1)], -1)
    np.testing.assert_allclose(np.asarray(sampling.token_confidence(x)), tok, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(sampling.scale_confidences(x, (1, 2, 4))), per_scale, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(sampling.confidence(x, (1, 2, 4))), per_scale.mean(-1), rtol=1e-5)
    listed = [x[:, :1], x[:, 1:3], x[:, 3:]]
    np.testing.assert_allclose(np.asarray(sampling.confidence(listed)), per_scale.mean(-1), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(sampling.confidence(x)), tok.mean(-1), rtol=1e-5)
    with pytest.raises(ConfigError):
        sampling.confidence(x, (1, 2, 3))


def test_best_of_n_picks_the_most_confident():
    rng = np.random.default_rng(0)
    n, b = 5, 4
    conf = rng.random((n, b)).astype(np.float32)
    tokens = rng.integers(0, 512, size=(n, b, 7)).astype(np.int32)
    acts = rng.normal(size=(n, b, 16, 7)).astype(np.float32)
    (t_best, a_best), idx = sampling.best_of_n((tokens, acts), conf)
    want = conf.argmax(0)
    np.testing.assert_array_equal(np.asarray(idx), want)
    np.testing.assert_array_equal(np.asarray(t_best), tokens[want, np.arange(b)])
    np.testing.assert_array_equal(np.asarray(a_best), acts[want, np.arange(b)])
    # one chunk (no batch axis), under jit
    (t1,), i1 = jax.jit(sampling.best_of_n)((tokens[:, 0],), conf[:, 0])
    assert int(i1) == int(conf[:, 0].argmax())
    np.testing.assert_array_equal(np.asarray(t1), tokens[conf[:, 0].argmax(), 0])


def test_best_of_n_over_keys():
    logits = jnp.asarray(np.random.default_rng(1).normal(size=(7, 16)).astype(np.float32))

    def sample_fn(key):
        k1, k2 = jax.random.split(key)
        noisy = logits + 2.0 * jax.random.normal(k2, logits.shape)  # a per-key model output
        ids = sampling.sample_tokens(noisy, k1, method="top_k", top_k=3)
        return {"ids": ids, "logits": noisy}, sampling.confidence(noisy)

    @jax.jit
    def run(key):  # the best-of-N pick and all N candidates, from the same keys
        return sampling.best_of_n_keys(sample_fn, key, 6), jax.vmap(sample_fn)(jax.random.split(key, 6))

    (best, conf, idx), (cands, confs) = run(jax.random.key(7))
    assert int(idx) == int(np.argmax(np.asarray(confs)))
    np.testing.assert_allclose(float(conf), float(np.max(np.asarray(confs))), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(best["ids"]), np.asarray(cands["ids"][int(idx)]))
    assert len(set(np.asarray(confs).tolist())) == 6  # the keys really gave different candidates
