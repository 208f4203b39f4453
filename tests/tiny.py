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
