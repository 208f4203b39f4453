"""The documented FLOP formula against XLA's own count of the compiled forward (matmul-dominated sizes)."""

import jax
import jax.numpy as jnp
import pytest

from mint_jax.models import gemma
from mint_jax.models.siglip import SigLIP, SigLIPConfig
from mint_jax.train import flops


def _xla_flops(fn, *args):
    cost = jax.jit(fn).lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return float(cost["flops"])


def test_gemma_mixture_flops_match_xla():
    c0 = gemma.GemmaConfig(width=256, depth=1, mlp_dim=1024, num_heads=4, num_kv_heads=1, head_dim=64)
    c1 = gemma.GemmaConfig(width=128, depth=1, mlp_dim=512, num_heads=4, num_kv_heads=1, head_dim=64)
    # one (unscanned) layer: XLA's count of a scanned while loop does not follow the trip count
    block = gemma.Block((c0, c1))
    x0, x1 = jnp.zeros((2, 96, 256)), jnp.zeros((2, 16, 128))
    pos, mask = jnp.zeros((2, 112), jnp.int32), jnp.ones((2, 112, 112), bool)
    params = block.init(jax.random.PRNGKey(0), [x0, x1], None, pos, mask, [None, None])
    got = _xla_flops(lambda p: block.apply(p, [x0, x1], None, pos, mask, [None, None])[0], params)
    want = 2 * flops.gemma_forward_flops((c0, c1), (96, 16))  # batch 2
    assert want == pytest.approx(got, rel=0.05)


def test_siglip_flops_match_xla():
    # depth 1: XLA's count of a scanned while loop does not follow the trip count
    c = SigLIPConfig(width=128, depth=1, mlp_dim=512, num_heads=2, patch=14, image_size=112, head_dim=256)
    m = SigLIP(c)
    x = jnp.zeros((3, 112, 112, 3))
    params = m.init(jax.random.PRNGKey(0), x)
    got = _xla_flops(lambda p: m.apply(p, x)[0], params)
    assert flops.siglip_forward_flops(c, 3) == pytest.approx(got, rel=0.05)


def test_mfu_and_train_factor():
    assert flops.train_step_flops(2.0) == 6.0
    assert flops.mfu(flops.H100_BF16_PEAK, 2.0) == pytest.approx(0.5)


def test_device_peaks_and_policy_flops():
    from mint_jax.configs.policy import get_preset

    assert flops.device_peak("NVIDIA H100 80GB HBM3") == flops.H100_BF16_PEAK
    assert flops.device_peak("cpu") is None
    assert flops.policy_train_flops_per_frame(get_preset("mint30m_dummy").policy) is None
    f4b = flops.policy_train_flops_per_frame(get_preset("mint4b_libero").policy)
    # 3 x (2 x ~2.9B backbone params x ~712 prefix tokens + SigLIP), i.e. ~1e13 per frame
    assert 5e12 < f4b < 3e13


def test_logger_reports_mfu(tmp_path):
    import json

    from mint_jax.train.logging import TrainLogger

    log = TrainLogger(
        tmp_path, total_steps=4, log_every=2, progress=False, tensorboard=False, flops_per_item=1e9, peak_flops=1e12
    )
    for step in range(1, 5):
        log.step(step, {"total": jnp.float32(1.0)}, batch_size=8)
    log.close()
    recs = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    last = recs[-1]
    assert last["mfu"] == pytest.approx(last["chunks_per_s"] * 1e9 / 1e12)
