"""Layer rematerialisation policies shared by the transformer stacks (Gemma, SigLIP): a name -> a
`jax.checkpoint` policy, applied per layer with `nn.remat` before the layer `nn.scan` (the parameter tree is
the same under every policy)."""

from __future__ import annotations

import flax.linen as nn
import jax

from mint_jax.errors import ConfigError

REMAT_POLICIES = {
    "none": None,  # no rematerialisation
    "nothing_saveable": jax.checkpoint_policies.nothing_saveable,  # openpi's choice: recompute each layer
    "dots_saveable": jax.checkpoint_policies.dots_with_no_batch_dims_saveable,  # keep matmul outputs
}


def remat_layer(layer_cls, policy: str, owner: str):
    """`layer_cls` wrapped for rematerialisation under `policy` (unchanged for 'none'); `owner` names the
    module in the error for an unknown policy."""
    if policy not in REMAT_POLICIES:
        raise ConfigError(f"{owner} remat must be one of {sorted(REMAT_POLICIES)}, got {policy!r}")
    if policy == "none":
        return layer_cls
    return nn.remat(layer_cls, prevent_cse=False, policy=REMAT_POLICIES[policy])
