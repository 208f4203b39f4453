"""Tiny configurations shared by the policy tests (random weights, CPU-sized)."""

from mint_jax.tokenizer.config import ActionLayout, SDATConfig

# the frozen SDAT of the policy tests: H = 8, scales 1 / 2 / 4 (7 tokens), codebook 32 x 8, single arm
SDAT_CFG = SDATConfig(
    horizon=8,
    layout=ActionLayout.single_arm(gripper_threshold=0.5, gripper_values=(0.0, 1.0)),
    ch=24,
    ch_mult=(1, 2),
    num_res_blocks=1,
    codebook_size=32,
    code_dim=8,
    scales=(1, 2, 4),
)


def sim_policy_config(state_dim: int | None = None, **kw):
    """The tiny state-only MINT policy config of the tests: `state_dim` (default: the MJX tasks' 16-D state), no
    camera, no text, width 32, one layer; `kw` overrides fields (e.g. the token layout of `SDAT_CFG`)."""
    from mint_jax.policy.config import ContextConfig, PolicyConfig
    from mint_jax.sim.tasks import STATE_DIM

    base = dict(
        context=ContextConfig(vision="none", text="none", state_dim=state_dim or STATE_DIM),
        width=32,
        depth=1,
        num_heads=2,
        head_dim=16,
        mlp_dim=64,
    )
    return PolicyConfig(**{**base, **kw})


def sim_policy(seed: int = 0):
    """A random MINT policy (`sim_policy_config`) on a random `SDAT_CFG` tokenizer: what the evaluator's tests drive
    the loop with."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mint_jax.policy.api import Policy
    from mint_jax.policy.weights import init_policy_params
    from mint_jax.tokenizer.model import SDAT

    pcfg = sim_policy_config(code_dim=SDAT_CFG.code_dim, codebook_size=SDAT_CFG.codebook_size, scales=SDAT_CFG.scales)
    # jitted: eager init dispatches op by op (22 s with both inits eager on the 2-core CPU). The tokenizer's init
    # compiles for 11 s even so: its leaves are drawn from their shapes instead (scales 1, biases 0, the rest N(0,
    # 0.05)), which is all a loop test needs of it
    pp = jax.jit(lambda k: init_policy_params(pcfg, k, load_pretrained=False))(jax.random.PRNGKey(seed))
    x = jax.ShapeDtypeStruct((1, SDAT_CFG.horizon, SDAT_CFG.action_dim), jnp.float32)
    shapes = jax.eval_shape(SDAT(SDAT_CFG).init, jax.random.PRNGKey(0), x)["params"]
    rng = np.random.default_rng(seed + 1)

    def draw(path, leaf):
        name = str(path[-1])
        if "scale" in name:
            return jnp.ones(leaf.shape, leaf.dtype)
        if "bias" in name:
            return jnp.zeros(leaf.shape, leaf.dtype)
        return jnp.asarray(rng.normal(0.0, 0.05, leaf.shape), leaf.dtype)

    tp = jax.tree_util.tree_map_with_path(draw, shapes)
    return Policy(pp, tp, pcfg, SDAT_CFG)
