"""The frozen SDAT tokenizer a policy is trained and served with: its token layout must be the policy's.

params, scfg, assets = load_frozen_tokenizer("runs/sdat_libero", pcfg, horizon=16)
check_tokenizer(pcfg, scfg)        # ConfigError naming every field that differs
"""

from __future__ import annotations

from mint_jax.errors import ConfigError
from mint_jax.policy.config import PolicyConfig
from mint_jax.tokenizer.checkpoint import load_tokenizer


class TokenizerMismatch(ConfigError):
    """The tokenizer's token layout is not the policy's; carries both (the CLI adds the presets that fit)."""

    def __init__(self, message: str, pcfg: PolicyConfig | None = None, scfg=None, horizon: int | None = None):
        super().__init__(message)
        self.pcfg, self.scfg, self.horizon = pcfg, scfg, horizon


def check_tokenizer(pcfg: PolicyConfig, scfg, horizon: int | None = None, where: str = "tokenizer", assets=None):
    """The policy's token layout must be the tokenizer's, and the tokenizer's statistics (in `assets`) its action
    size: name every field that differs. The data's action size is checked against the statistics by the loader."""
    diffs = []
    for name, a, b in (
        ("scales", tuple(pcfg.scales), tuple(scfg.scales)),
        ("codebook_size", pcfg.codebook_size, scfg.codebook_size),
        ("code_dim", pcfg.code_dim, scfg.code_dim),
    ):
        if a != b:
            diffs.append(f"{name}: policy {a} vs tokenizer {b}")
    if horizon is not None and horizon != scfg.horizon:
        diffs.append(f"horizon: data {horizon} vs tokenizer {scfg.horizon}")
    stats = (assets or {}).get("norm_stats") or {}
    stats_dim = len(stats.get("norm_stats", {}).get("actions", {}).get("mean", ())) or None
    if stats_dim is not None and stats_dim != scfg.action_dim:
        diffs.append(f"action_dim: the tokenizer's statistics have {stats_dim}, its layout {scfg.action_dim}")
    if diffs:
        raise TokenizerMismatch(f"{where} does not match the policy config: " + "; ".join(diffs), pcfg, scfg, horizon)


def load_frozen_tokenizer(path, pcfg: PolicyConfig, horizon: int):
    if not path:
        raise ConfigError(
            "policy training needs a tokenizer: pass --tokenizer CKPT_DIR (a `mint train "
            "tokenizer` workdir or a `mint convert sdat-torch` checkpoint), or fine-tune with --init-from "
            "POLICY_CKPT (its tokenizer)"
        )
    params, scfg, assets = load_tokenizer(path)
    check_tokenizer(pcfg, scfg, horizon, where=f"tokenizer {path}", assets=assets)
    return params, scfg, assets
