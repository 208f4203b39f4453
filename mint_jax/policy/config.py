"""Typed, frozen configuration of the next-scale policy (presets live in `configs/policy.py`).

`PolicyConfig` is the architecture: the transformer (width, depth, heads, conditioning), the token
vocabulary and scales (they must match the SDAT tokenizer the policy is trained on), and the context
encoders (`ContextConfig`). Everything a checkpoint needs to rebuild the model is in here, and
`to_dict` / `from_dict` round-trip it through the checkpoint's JSON assets.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from mint_jax.errors import ConfigError

CONDITIONINGS = ("film", "adaln", "none")
START_TOKENS = ("learned", "cond")
VISION = ("small", "siglip", "dinov2", "siglip+dinov2", "paligemma", "none")
TEXT = ("bytes", "bert", "paligemma", "none")
PROMPT_FORMATS = ("plain", "pi05")
BACKBONES = ("mint", "paligemma")
FREEZE = ("none", "vision", "backbone")
INTENTS = ("codebook", "hidden")


@dataclasses.dataclass(frozen=True)
class ContextConfig:
    """What the context prefix is made of.

    vision:       'small'  a conv encoder trained from scratch (default: needs no downloaded weights),
                  'siglip' / 'dinov2' / 'siglip+dinov2' frozen pretrained ViTs (SigLIP from an openpi
                  checkpoint, DINOv2 from HF safetensors; the pair's patch features are concatenated, as
                  the paper and OpenVLA do), 'paligemma' the MINT-4B backbone's own SigLIP (its tokens
                  join the Gemma prefix), 'none' no images.
    cameras:      camera names read from the observation's `images` dict, in this order.
    image_size:   (H, W) the encoder takes; observations of another size are an error.
    patch:        the small encoder's total stride (tokens per camera = (H/patch) * (W/patch)).
    vision_width: channels of the small encoder's last stage.
    text:         'bytes'  UTF-8 bytes with a learned embedding (trained from scratch, no weights),
                  'bert'   a frozen BERT-family encoder (HF safetensors + tokenizer.json, e.g. MiniLM-L6),
                  'paligemma' PaliGemma's SentencePiece tokenizer (text_encoder_path = the .model file;
                           MINT-4B: the ids go through the Gemma embedder),
                  'none'   no language (MINT-Zero: the instruction is dropped).
    prompt_format: 'plain' the instruction alone; 'pi05' π0.5's "Task: ..., State: <256-bin state>;\nAction: "
                  (the normalised state, zero-padded to state_dim, enters as text: MINT-4B / π0.5).
    max_text_len: language tokens kept in the context (longer prompts are an error, not truncated).
    text_tokens:  language tokens join the context prefix (default); False: the instruction enters only
                  through the pooled FiLM/AdaLN condition, a much shorter context (small CPU models).
    state_dim:    proprio state size (0: no state token); the loader's `state` is zero-padded to it.
    """

    vision: str = "small"
    cameras: tuple[str, ...] = ("primary", "wrist")
    image_size: tuple[int, int] = (224, 224)
    patch: int = 16
    vision_width: int = 256
    text: str = "bytes"
    max_text_len: int = 64
    text_tokens: bool = True
    state_dim: int = 8
    prompt_format: str = "plain"
    text_encoder_path: str | None = None  # folder with model.safetensors + tokenizer.json ('bert'), or
    # PaliGemma's tokenizer.model ('paligemma')
    vision_encoder_path: str | None = None  # 'siglip': a π0.5 / PaliGemma openpi checkpoint (its PaliGemma/img);
    # `patch` 14 and image_size 224 must match it
    dinov2_path: str | None = None  # 'dinov2': a HF DINOv2 folder (config.json + model.safetensors)

    def __post_init__(self):
        if self.vision not in VISION:
            raise ConfigError(f"ContextConfig.vision='{self.vision}' is not one of {VISION}")
        if self.text not in TEXT:
            raise ConfigError(f"ContextConfig.text='{self.text}' is not one of {TEXT}")
        if self.prompt_format not in PROMPT_FORMATS:
            raise ConfigError(f"ContextConfig.prompt_format='{self.prompt_format}' is not one of {PROMPT_FORMATS}")
        if self.prompt_format == "pi05" and self.text == "none":
            raise ConfigError("prompt_format 'pi05' puts the state into the prompt: it needs a text tokenizer")
        if self.vision != "none" and not self.cameras:
            raise ConfigError("ContextConfig.cameras is empty but vision is on")
        h, w = self.image_size
        if self.vision == "small" and (h % self.patch or w % self.patch or self.patch & (self.patch - 1)):
            raise ConfigError(f"image_size {self.image_size} must be a multiple of patch {self.patch}, a power of two")
        if "siglip" in self.vision and not self.vision_encoder_path:
            raise ConfigError(f"vision '{self.vision}' needs vision_encoder_path (an openpi π0.5/PaliGemma checkpoint)")
        if "dinov2" in self.vision and not self.dinov2_path:
            raise ConfigError(f"vision '{self.vision}' needs dinov2_path (a HF DINOv2 folder)")
        if self.vision != "none" and (h % self.patch or w % self.patch):
            raise ConfigError(f"image_size {self.image_size} must be a multiple of patch {self.patch}")
        if self.text == "paligemma" and not self.text_encoder_path:
            raise ConfigError("text 'paligemma' needs text_encoder_path (PaliGemma's SentencePiece tokenizer.model)")
        if self.text == "bert" and not self.text_encoder_path:
            raise ConfigError(
                "text 'bert' needs text_encoder_path (a folder with config.json, model.safetensors, tokenizer.json)"
            )
        if self.max_text_len < 1 or self.state_dim < 0:
            raise ConfigError(f"max_text_len {self.max_text_len} must be >= 1 and state_dim {self.state_dim} >= 0")

    @property
    def tokens_per_camera(self) -> int:
        h, w = self.image_size
        return (h // self.patch) * (w // self.patch)


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """The next-scale transformer.

    width/depth/num_heads/head_dim/mlp_dim: transformer size (attention inner width num_heads*head_dim
                  may differ from `width`, as in the paper's 12 heads at width 256).
    conditioning: 'film' (the paper: FiLM on every block's normed input from the pooled language/state
                  condition), 'adaln' (the authors' release: AdaLN-Zero shift/scale/gate), 'none'.
    scales / codebook_size / code_dim: the SDAT token layout (checked against the tokenizer).
    start_token:  scale-1 input: 'learned' (one vector, MINT-4B) or 'cond' (an MLP of the condition,
                  MINT-Light's `start_query`).
    intent:       the ensembling intent vector: 'codebook' (E[s1], MINT-4B) or 'hidden' (the final
                  hidden state at the scale-1 positions, MINT-Light).
    label_smoothing: cross-entropy label smoothing.
    backbone:     'mint' the transformer above (MINT-30M); 'paligemma' MINT-4B (`policy/mint4b.py`): PaliGemma
                  prefix + a Gemma action expert; width/depth/heads/mlp_dim/conditioning/start_token are then
                  set by `paligemma` / `expert` and ignored.
    paligemma:    'pi05' (SigLIP So400m/14 + Gemma-2B, π0.5's sizes) or 'dummy' (the π0.5 tiny fixture's sizes).
    expert:       the action expert's Gemma variant ('gemma_300m'; 'dummy' with paligemma 'dummy').
    expert_adarms: the expert uses π0.5's adaRMS norms (one learned condition), so π0.5's own expert
                  weights load; default plain RMSNorm (a fresh expert, as the paper).
    remat:        layer rematerialisation policy of Gemma and SigLIP (`models/remat.REMAT_POLICIES`).
    layer_unroll: layers per iteration of every layer loop (the transformer's, SigLIP's, Gemma's): 1 a
                  loop (smallest program, fastest compile; training), >= depth no loop (a GPU pays a
                  host round trip per loop iteration, which batch-1 inference feels). Parameters and
                  outputs are the same either way.
    attention:    MINT-4B's Gemma attention: 'einsum' (openpi's), 'xla' / 'cudnn' (`jax.nn.dot_product_attention`;
                  'cudnn' its fused kernel, NVIDIA GPUs only: MINT-4B's train step 3-5% faster on an H100,
                  benchmarks/README.md; odd sequence lengths are padded with masked keys).
    freeze:       'none' | 'vision' (SigLIP gets no update) | 'backbone' (SigLIP + the PaliGemma LLM; only
                  the expert and MINT's heads train).
    """

    context: ContextConfig = ContextConfig()
    width: int = 256
    depth: int = 8
    num_heads: int = 12
    head_dim: int = 32
    mlp_dim: int = 1024
    conditioning: str = "film"
    dropout: float = 0.0
    scales: tuple[int, ...] = (1, 2, 4)
    codebook_size: int = 512
    code_dim: int = 32
    start_token: str = "cond"
    intent: str = "hidden"
    label_smoothing: float = 0.0
    dtype: str = "float32"  # compute dtype ('bfloat16' on accelerators); params stay float32
    backbone: str = "mint"
    paligemma: str = "pi05"
    expert: str = "gemma_300m"
    expert_adarms: bool = False
    remat: str = "nothing_saveable"
    layer_unroll: int = 1
    attention: str = "einsum"
    freeze: str = "none"

    def __post_init__(self):
        if self.backbone not in BACKBONES:
            raise ConfigError(f"PolicyConfig.backbone='{self.backbone}' is not one of {BACKBONES}")
        if self.freeze not in FREEZE:
            raise ConfigError(f"PolicyConfig.freeze='{self.freeze}' is not one of {FREEZE}")
        if self.paligemma not in ("pi05", "dummy"):
            raise ConfigError(f"PolicyConfig.paligemma='{self.paligemma}' is not 'pi05' or 'dummy'")
        ctx = self.context
        if self.backbone == "paligemma":
            if ctx.vision != "paligemma" or ctx.text not in ("paligemma", "bytes"):
                raise ConfigError(
                    f"backbone 'paligemma' reads images through its own SigLIP and the prompt through "
                    f"Gemma: context vision must be 'paligemma' (got '{ctx.vision}') and text "
                    f"'paligemma' or 'bytes' (got '{ctx.text}')"
                )
            if tuple(ctx.image_size) != (224, 224) or ctx.patch != 14:
                raise ConfigError(
                    f"PaliGemma's SigLIP takes 224x224 images in 14-pixel patches, got image_size "
                    f"{ctx.image_size} patch {ctx.patch}"
                )
        elif ctx.vision == "paligemma" or ctx.text == "paligemma":
            raise ConfigError("context vision/text 'paligemma' belong to backbone 'paligemma' (MINT-4B)")
        elif self.freeze != "none":
            raise ConfigError(
                "freeze 'vision' / 'backbone' applies to backbone 'paligemma' (MINT-30M's "
                "pretrained encoders are always frozen)"
            )
        if self.conditioning not in CONDITIONINGS:
            raise ConfigError(f"PolicyConfig.conditioning='{self.conditioning}' is not one of {CONDITIONINGS}")
        if self.start_token not in START_TOKENS:
            raise ConfigError(f"PolicyConfig.start_token='{self.start_token}' is not one of {START_TOKENS}")
        if self.intent not in INTENTS:
            raise ConfigError(f"PolicyConfig.intent='{self.intent}' is not one of {INTENTS}")
        if self.dtype not in ("float32", "bfloat16"):
            raise ConfigError(f"PolicyConfig.dtype='{self.dtype}' is not float32 or bfloat16")
        for name in ("width", "depth", "num_heads", "head_dim", "mlp_dim", "codebook_size", "code_dim"):
            if getattr(self, name) < 1:
                raise ConfigError(f"PolicyConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.scales or any(n < 1 for n in self.scales):
            raise ConfigError(f"PolicyConfig.scales must be positive token counts, got {self.scales}")
        if self.attention not in ("einsum", "xla", "cudnn"):
            raise ConfigError(f"PolicyConfig.attention='{self.attention}' is not 'einsum', 'xla' or 'cudnn'")
        if self.layer_unroll < 1:
            raise ConfigError(f"PolicyConfig.layer_unroll must be >= 1, got {self.layer_unroll}")
        if not 0.0 <= self.label_smoothing < 1.0:
            raise ConfigError(f"label_smoothing must be in [0, 1), got {self.label_smoothing}")

    @property
    def num_scales(self) -> int:
        return len(self.scales)

    @property
    def num_action_tokens(self) -> int:
        return sum(self.scales)

    def replace(self, **kw) -> PolicyConfig:
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @staticmethod
    def from_dict(d: dict[str, Any]) -> PolicyConfig:
        d = dict(d)
        ctx = dict(d.pop("context", {}))
        for k in ("cameras", "image_size"):
            if k in ctx:
                ctx[k] = tuple(ctx[k])
        if "scales" in d:
            d["scales"] = tuple(d["scales"])
        known = {f.name for f in dataclasses.fields(PolicyConfig)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(f"policy config has unknown keys {unknown}")
        return PolicyConfig(context=ContextConfig(**ctx), **d)
