"""Model FLOPs of MINT-4B (and its parts), for throughput / MFU reports.

Counted: every matmul as 2·M·N·K (multiply + add); elementwise ops, norms, softmax, RoPE are left out
(< 1% at these widths). Attention scores and the probability-weighted sum count the full T x S
matrix (dense kernels compute masked entries too). A training step is 3x the forward (forward +
backward through activations + backward through weights): *model* FLOPs, so recomputation by remat is
not counted, as in the PaLM MFU definition. MFU = model FLOPs / step time / peak FLOP/s.

Per Gemma layer and expert with T_e query tokens of width D (N heads, K kv heads, head dim H, MLP F):

    projections  2·T_e·D·H·(N + 2K)  +  2·T_e·N·H·D      attention  4·T·S·N·H   (T = all queries, S = keys)
    MLP          2·T_e·D·F·3

SigLIP per image with P patches (width D, MLP F, patch p, head to D_llm):

    2·P·(3p²)·D  +  layers·(2·P·D·4D + 4·P²·D + 2·P·D·F·2)  +  2·P·D·D_llm

Checked against XLA's own count of a compiled forward in `tests/test_flops.py`.
"""

from __future__ import annotations

from mint_jax.models.gemma import GemmaConfig
from mint_jax.models.siglip import SigLIPConfig
from mint_jax.policy.mint4b import paligemma_config

H100_BF16_PEAK = 989.4e12  # dense bf16 tensor-core FLOP/s of an H100 SXM (datasheet; sparsity excluded)


def gemma_forward_flops(experts: tuple[GemmaConfig, ...], tokens: tuple[int, ...], keys: int | None = None) -> float:
    """One forward of the mixture Gemma: `tokens[i]` query tokens through expert i (0 to skip), attending
    `keys` keys (default: all the queries, a joint pass)."""
    t = sum(tokens)
    s = t if keys is None else keys
    c0 = experts[0]
    flops = 0.0
    for c, te in zip(experts, tokens):
        proj = (
            2 * te * c.width * c.head_dim * (c.num_heads + 2 * c.num_kv_heads)
            + 2 * te * c.num_heads * c.head_dim * c.width
        )
        flops += c.depth * (proj + 6 * te * c.width * c.mlp_dim)
    flops += c0.depth * 4 * t * s * c0.num_heads * c0.head_dim
    return flops


def siglip_forward_flops(c: SigLIPConfig, images: int) -> float:
    p, d = c.num_patches, c.width
    per = 2 * p * 3 * c.patch**2 * d + c.depth * (2 * p * d * 4 * d + 4 * p * p * d + 4 * p * d * c.mlp_dim)
    per += 2 * p * d * c.head_dim
    return images * per


def mint4b_forward_flops(
    pg, cameras: int, prompt_len: int, num_action_tokens: int, codebook_size: int, code_dim: int, batch: int = 1
) -> float:
    """One joint (teacher-forced) forward of MINT-4B: SigLIP on every camera, the prefix through the LLM,
    the action tokens through the expert, MINT's code projections. `pg`: PaliGemmaConfig."""
    prefix = cameras * pg.siglip.num_patches + prompt_len
    f = siglip_forward_flops(pg.siglip, cameras)
    f += gemma_forward_flops(pg.experts, (prefix, num_action_tokens))
    w = pg.expert.width
    f += 2 * num_action_tokens * (code_dim * w + w * codebook_size)
    return batch * f


def train_step_flops(forward_flops: float) -> float:
    return 3.0 * forward_flops


def mfu(flops: float, seconds: float, peak: float = H100_BF16_PEAK) -> float:
    return flops / seconds / peak


# dense bf16 peak FLOP/s per device (datasheets), by `jax.Device.device_kind` prefix
PEAKS = {
    "NVIDIA H100": H100_BF16_PEAK,
    "NVIDIA H200": H100_BF16_PEAK,
    "NVIDIA A100": 312e12,
    "TPU v4": 275e12,
    "TPU v5p": 459e12,
    "TPU v5 lite": 197e12,
    "TPU v6 lite": 918e12,
}


def device_peak(device_kind: str) -> float | None:
    """Peak of one device of this kind, or None (CPUs, unknown accelerators: no MFU is reported)."""
    for prefix, peak in PEAKS.items():
        if device_kind.startswith(prefix):
            return peak
    return None


def policy_train_flops_per_frame(pcfg) -> float | None:
    """Model FLOPs of one training frame of a policy config (MINT-4B; None for MINT-30M, no formula yet)."""
    if pcfg.backbone != "paligemma":
        return None

    ctx = pcfg.context
    return train_step_flops(
        mint4b_forward_flops(
            paligemma_config(pcfg),
            len(ctx.cameras),
            ctx.max_text_len,
            pcfg.num_action_tokens,
            pcfg.codebook_size,
            pcfg.code_dim,
        )
    )
