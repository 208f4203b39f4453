"""Build a tiny MINT-4B with the authors' own code (RenMing-Huang/MINT lerobot_policy_mint + LeRobot 0.5.1), random
weights, run it on the CPU, and write the parity fixture for mint_jax's `mint convert mint-lerobot`.

Usage: PYTHONPATH=/work/release_src/src:/work/release_src/policy/lerobot_policy_mint/src \
       /work/torchenv/bin/python make_fixture.py OUT_DIR
"""

import json
import pathlib
import sys

import numpy as np
import torch
import yaml
from safetensors.torch import save_file

OUT = pathlib.Path(sys.argv[1])
SEED = int(sys.argv[2]) if len(sys.argv) > 2 else 0
SHARP = float(sys.argv[3]) if len(sys.argv) > 3 else 3.0
torch.manual_seed(SEED)
rng = np.random.default_rng(SEED)

# ---------------------------------------------------------------- the tokenizer folder (release yaml layout)
TOK = dict(
    horizon=8,
    action_dim=7,
    action_norm_mode="none",
    codebook_size=64,
    codebook_dim=8,
    ch=24,
    ch_mult=[1, 2],
    dropout=0.0,
    patchwise=dict(enable=True, d_embed=8, grouped_depth=2, norm="layer"),
    beta=0.25,
    znorm=True,
    quant_conv_ks=3,
    quant_resi=0.5,
    share_quant_resi=0,
    patch_nums=[1, 2, 4],
    vae_init=-0.1,
    vocab_init=-1,
)
tok_dir = OUT / "tokenizer"
tok_dir.mkdir(parents=True, exist_ok=True)
# as the release's SDAT trainer saves a run (SDAT/core.py save_vqvae_configs): train_config.yaml (flat) and the
# runtime config.yaml (model_cfg / quant_cfg) that the policy's MINTConfig reads
(tok_dir / "train_config.yaml").write_text(yaml.safe_dump(TOK, sort_keys=False))
MODEL_KEYS = ("codebook_size", "codebook_dim", "ch", "ch_mult", "action_dim", "dropout", "patchwise")
QUANT_KEYS = (
    "beta",
    "znorm",
    "quant_conv_ks",
    "quant_resi",
    "share_quant_resi",
    "patch_nums",
    "vae_init",
    "vocab_init",
)
runtime = {
    "horizon": TOK["horizon"],
    "patch_size": 1,
    "model_cfg": {k: TOK[k] for k in MODEL_KEYS},
    "quant_cfg": {**{k: TOK[k] for k in QUANT_KEYS}, "codebook_reset": None},
}
(tok_dir / "config.yaml").write_text(yaml.safe_dump(runtime, sort_keys=False))

# ---------------------------------------------------------------- the release's code at tiny sizes
import lerobot_policy_mint  # noqa: E402, F401  (the package as published: its __init__ imports lerobot)
from lerobot.configs.types import FeatureType, PolicyFeature  # noqa: E402
from lerobot_policy_mint import modeling_mint as mm  # noqa: E402
from lerobot_policy_mint.configuration_mint import MINTConfig  # noqa: E402

# sizes only: openpi's 'dummy' Gemma (the release's get_gemma_config knows gemma_300m / gemma_2b) and a 2-layer
# width-32 SigLIP (the release fixes So400m's); every code path is the release's
TINY = mm.GemmaConfig(width=64, depth=4, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16)
mm.get_gemma_config = lambda variant: TINY
_PG = mm.PaliGemmaForConditionalGenerationWithPiGemma


def tiny_paligemma(config):
    v = config.vision_config
    v.hidden_size, v.num_hidden_layers, v.intermediate_size, v.num_attention_heads = 32, 2, 64, 2
    v.projection_dim = 64
    config.text_config.vocab_size = 2048
    return _PG(config=config)


mm.PaliGemmaForConditionalGenerationWithPiGemma = tiny_paligemma

# the release's VQ-VAE reads its runtime settings from the folder of the weights file: write random SDAT weights
# first (the policy overwrites them with its own copy anyway, as LeRobot's from_pretrained does)
vq = mm.MultiScaleVQVAE(
    seq_dim=8,
    codebook_size=TOK["codebook_size"],
    codebook_dim=TOK["codebook_dim"],
    ch=TOK["ch"],
    patch_nums=tuple(TOK["patch_nums"]),
    ch_mult=tuple(TOK["ch_mult"]),
    using_znorm=TOK["znorm"],
    quant_conv_ks=TOK["quant_conv_ks"],
    quant_resi=TOK["quant_resi"],
    share_quant_resi=TOK["share_quant_resi"],
    patchwise=TOK["patchwise"],
)
save_file({k: v.contiguous() for k, v in vq.state_dict().items()}, str(tok_dir / "model.safetensors"))

feats_in = {
    "observation.images.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 256, 256)),
    "observation.images.image2": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 256, 256)),
    "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
}
feats_out = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
cfg = MINTConfig(
    vqvae_name_or_path=str(tok_dir / "model.safetensors"),
    chunk_size=TOK["horizon"],
    n_action_steps=4,
    max_state_dim=32,
    tokenizer_max_length=24,
    input_features=feats_in,
    output_features=feats_out,
    device="cpu",
)
policy = mm.MINTPolicy(cfg)
model = policy.model.eval()

# ---------------------------------------------------------------- random weights (every tensor, so each mapping counts)
with torch.no_grad():
    for name, p in model.named_parameters():
        if name.startswith("multi_scale_vqvae."):
            if p.ndim == 1:
                p.add_(0.1 * torch.randn_like(p))
            continue
        if p.ndim == 1 or "norm" in name:  # norms (zero-init RMSNorm weights), biases
            p.copy_((1.0 if "layer_norm" in name or "post_layernorm" in name else 0.0) + 0.1 * torch.randn_like(p))
        elif "embed_tokens" in name or "level_embs" in name or "position_embedding" in name:
            p.copy_(0.3 * torch.randn_like(p))
        elif name.endswith("sos_token"):
            p.copy_(0.5 * torch.randn_like(p))
        else:  # sharper attention and logits than 1/sqrt(fan_in) so the tokens depend on the inputs
            fan_in = p[0].numel()
            gain = SHARP if any(s in name for s in ("q_proj", "k_proj", "vq_code_out_proj")) else 1.0
            p.copy_(gain * torch.randn_like(p) / fan_in**0.5)

# ---------------------------------------------------------------- inputs
B, T = 2, 24
blocks = rng.integers(0, 256, (2, B, 28, 28, 3), dtype=np.uint8)
images_u8 = np.repeat(np.repeat(blocks, 8, axis=2), 8, axis=3)  # (camera, B, 224, 224, 3): compresses
image_masks = np.array([[True, True], [True, False]])  # (camera, B): example 1 without its second camera
tokens = rng.integers(0, 2048, (B, T)).astype(np.int64)
n_valid = np.array([20, 13])
text_mask = np.arange(T)[None] < n_valid[:, None]
tokens = np.where(text_mask, tokens, 0)

images = [torch.from_numpy(images_u8[c]).float().div(255.0).mul(2.0).sub(1.0).permute(0, 3, 1, 2) for c in range(2)]
img_masks = [torch.from_numpy(image_masks[c]) for c in range(2)]
tok_t, mask_t = torch.from_numpy(tokens), torch.from_numpy(text_mask)

# ---------------------------------------------------------------- the release's inference, recorded
logits, idx, raw = [], [], []
model.vq_code_out_proj.register_forward_hook(lambda m, i, o: logits.append(o.detach().clone()))
_sample = model.sample_with_top_k_top_p_
model.sample_with_top_k_top_p_ = lambda *a, **k: (lambda r: idx.append(r[:, :, 0].clone()) or r)(_sample(*a, **k))
_std = model._to_standard_action_tensor
model._to_standard_action_tensor = lambda t: (raw.append(t.clone()), _std(t))[1]
with torch.no_grad():
    actions, intent = model.sample_actions(images, img_masks, tok_t, mask_t)
sample_logits = list(logits)

# teacher-forced training pass on given actions (gripper -1 open / +1 closed; padded to max_action_dim 8)
act = np.concatenate(
    [0.5 * rng.standard_normal((B, TOK["horizon"], 6)), rng.choice([-1.0, 1.0], (B, TOK["horizon"], 1))], axis=-1
).astype(np.float32)
act_t = torch.from_numpy(np.concatenate([act, np.zeros((B, TOK["horizon"], 1), np.float32)], axis=-1))
logits.clear()
with torch.no_grad():
    loss = model.forward(images, img_masks, tok_t, mask_t, act_t)
    gt = torch.cat(model.multi_scale_vqvae.inp_to_idxBl(act_t), dim=1)
train_logits = logits[0]

top2 = torch.cat([lg.topk(2, dim=-1).values for lg in sample_logits], dim=1)
margin = float((top2[..., 0] - top2[..., 1]).min())
print("tokens", [i.tolist() for i in idx], "min top-2 logit gap", margin)

# ---------------------------------------------------------------- write the policy folder as LeRobot saves it
pol_dir = OUT / "policy"
policy.save_pretrained(pol_dir)
conf = json.loads((pol_dir / "config.json").read_text())
conf["paligemma_variant"] = conf["action_expert_variant"] = "dummy"  # the sizes it was built with (see README)
conf["vqvae_name_or_path"] = "tokenizer/model.safetensors"
(pol_dir / "config.json").write_text(json.dumps(conf, indent=4))
state = rng.standard_normal((50, 8))
acts = rng.standard_normal((50, 7))
stats = {}
for feat, x in (("observation.state", state), ("action", acts)):
    for s, v in (
        ("mean", x.mean(0)),
        ("std", x.std(0)),
        ("min", x.min(0)),
        ("max", x.max(0)),
        ("q01", np.quantile(x, 0.01, 0)),
        ("q99", np.quantile(x, 0.99, 0)),
    ):
        stats[f"{feat}.{s}"] = torch.tensor(v, dtype=torch.float32)
save_file(stats, str(pol_dir / "policy_preprocessor_step_2_normalizer_processor.safetensors"))

np.savez_compressed(
    OUT / "reference.npz",
    images_primary=images_u8[0],
    images_wrist=images_u8[1],
    image_masks_primary=image_masks[0],
    image_masks_wrist=image_masks[1],
    text_ids=tokens.astype(np.int32),
    text_mask=text_mask,
    **{f"idx_s{k + 1}": i.numpy().astype(np.int32) for k, i in enumerate(idx)},
    **{f"logits_s{k + 1}": lg.numpy() for k, lg in enumerate(sample_logits)},
    raw=raw[0].numpy(),
    actions=actions.numpy(),
    intent=intent.numpy(),
    train_actions=act,
    train_tokens=gt.numpy().astype(np.int32),
    train_logits=train_logits.numpy(),
    train_loss=loss.numpy(),
    min_top2_gap=np.float32(margin),
)
print("actions", actions.shape, "raw", raw[0].shape, "intent", intent.shape, "loss", loss.shape)
