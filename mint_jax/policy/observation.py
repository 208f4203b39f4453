"""Observations: a loader batch or a user's raw dict -> the checked arrays the policy takes.

    obs = make_observation(cfg, images={'primary': img_HW3, ...}, state=s, prompt="pick up the bowl")
    obs = observation_from_batch(cfg, loader_batch)          # training / evaluation

The result (numpy, batch-leading) has exactly the keys `policy/context.py` reads: `images`,
`image_masks` (per configured camera), `state` (zero-padded to `state_dim`), `text_ids` /
`text_mask` (the prompt tokenised on the host). Checks name the key and shape: a configured camera
missing from the observation, an image of another size than `image_size`, a state longer than
`state_dim`, a prompt longer than `max_text_len` tokens.
"""

from __future__ import annotations

import functools

import numpy as np

from mint_jax.errors import MintError
from mint_jax.models.byte_text import encode_texts
from mint_jax.models.paligemma_prompt import PaligemmaTokenizer, sentencepiece_calls
from mint_jax.models.wordpiece import WordPieceTokenizer
from mint_jax.policy.config import ContextConfig, PolicyConfig


class ObservationError(MintError):
    pass


@functools.lru_cache(maxsize=4)
def _wordpiece(path: str):

    return WordPieceTokenizer.from_dir(path)


@functools.lru_cache(maxsize=4)
def _sentencepiece(path: str, max_len: int):

    return PaligemmaTokenizer(path, max_len=max_len)


def format_prompts(ctx: ContextConfig, prompts, states=None) -> list[str]:
    """'plain': the prompts; 'pi05': π0.5's "Task: ..., State: <bins>;\nAction: " (needs the normalised states)."""
    if ctx.prompt_format == "plain":
        return list(prompts)

    if states is None:
        raise ObservationError("prompt_format 'pi05' writes the state into the prompt: the observation has no state")
    return [sentencepiece_calls(p, s)[0][0] for p, s in zip(prompts, np.asarray(states))]


def tokenize_prompts(ctx: ContextConfig, prompts, states=None) -> tuple[np.ndarray, np.ndarray]:
    """Prompts (and, for prompt_format 'pi05', the normalised states) -> (ids (B, max_text_len) int32,
    mask (B, max_text_len) bool) for the configured text encoder."""
    if ctx.text == "paligemma":
        if not ctx.text_encoder_path:
            raise ObservationError("text 'paligemma' needs ContextConfig.text_encoder_path (tokenizer.model)")
        tok = _sentencepiece(ctx.text_encoder_path, ctx.max_text_len)
        return tok.tokenize_batch(list(prompts), None if ctx.prompt_format == "plain" else np.asarray(states))
    if ctx.text == "bytes":
        return encode_texts(format_prompts(ctx, prompts, states), ctx.max_text_len)
    if ctx.text == "bert":
        if not ctx.text_encoder_path:
            raise ObservationError(
                "text encoder 'bert' needs ContextConfig.text_encoder_path (a folder "
                "with tokenizer.json and model.safetensors)"
            )
        return _wordpiece(ctx.text_encoder_path).encode_batch(list(prompts), ctx.max_text_len)
    raise ObservationError(f"text encoder '{ctx.text}' takes no prompt")


def trim_text_padding(ids, mask, multiple: int = 8):
    """(ids, mask) (B, L) -> the same without the trailing columns no prompt uses, kept to a multiple of
    `multiple` (fewer distinct shapes): the language tokens past a prompt's end are hidden from attention and
    from the pooled condition, so the context without them encodes the same (up to float summation order).
    The evaluator's prompts are fixed for a whole run: each plan then attends over only what is there."""
    ids, mask = np.asarray(ids), np.asarray(mask, bool)
    used = np.flatnonzero(mask.any(axis=0))
    keep = 0 if used.size == 0 else int(used[-1]) + 1
    keep = min(ids.shape[1], max(multiple, -(-keep // multiple) * multiple))
    return ids[:, :keep], mask[:, :keep]


def _check_images(ctx: ContextConfig, images, masks, batch: int | None):
    out_i, out_m = {}, {}
    if ctx.vision == "none":
        return out_i, out_m, batch
    images = images or {}
    h, w = ctx.image_size
    for cam in ctx.cameras:
        if cam not in images:
            raise ObservationError(
                f"observation has no image for camera '{cam}' (images has "
                f"{sorted(images)}; the policy reads {list(ctx.cameras)})"
            )
        img = np.asarray(images[cam])
        if img.ndim != 4 or img.shape[1:] != (h, w, 3):
            raise ObservationError(
                f"images['{cam}'] has shape {img.shape}, expected (B, {h}, {w}, 3) uint8 "
                f"(the policy's image_size {ctx.image_size})"
            )
        if batch is not None and img.shape[0] != batch:
            raise ObservationError(f"images['{cam}'] has batch {img.shape[0]}, other inputs {batch}")
        batch = img.shape[0]
        if img.dtype != np.uint8:
            raise ObservationError(f"images['{cam}'] has dtype {img.dtype}, expected uint8 pixels 0..255")
        out_i[cam] = img
        m = np.ones(batch, bool) if masks is None or cam not in masks else np.asarray(masks[cam], bool).reshape(batch)
        out_m[cam] = m
    return out_i, out_m, batch


def _check_state(ctx: ContextConfig, state, batch: int | None):
    if not ctx.state_dim:
        return None, batch
    if state is None:
        raise ObservationError(f"observation has no 'state' (the policy takes a {ctx.state_dim}-D state)")
    s = np.asarray(state, np.float32)
    if s.ndim != 2 or s.shape[1] > ctx.state_dim:
        raise ObservationError(f"state has shape {s.shape}, expected (B, <= {ctx.state_dim})")
    if batch is not None and s.shape[0] != batch:
        raise ObservationError(f"state has batch {s.shape[0]}, images {batch}")
    if not np.isfinite(s).all():
        raise ObservationError("state contains NaN/inf")
    if s.shape[1] < ctx.state_dim:
        s = np.concatenate([s, np.zeros((s.shape[0], ctx.state_dim - s.shape[1]), np.float32)], axis=1)
    return s, s.shape[0]


def make_observation(cfg: PolicyConfig, *, images=None, image_masks=None, state=None, prompt=None) -> dict:
    """Batched inputs (leading axis B; a single unbatched image (H, W, 3) / state (S,) / prompt str
    is promoted to B = 1) -> the policy's observation dict."""
    ctx = cfg.context
    if images is not None:
        images = {k: (np.asarray(v)[None] if np.ndim(v) == 3 else v) for k, v in images.items()}
    if state is not None and np.ndim(state) == 1:
        state = np.asarray(state)[None]
    if isinstance(prompt, (str, bytes)):
        prompt = [prompt]
    imgs, masks, batch = _check_images(ctx, images, image_masks, None)
    s, batch = _check_state(ctx, state, batch)
    obs = {}
    if imgs:
        obs["images"], obs["image_masks"] = imgs, masks
    if s is not None:
        obs["state"] = s
    if ctx.text != "none":
        if prompt is None:
            raise ObservationError(
                "observation has no prompt (the policy is language-conditioned; MINT-Zero presets take none)"
            )
        if batch is not None and len(prompt) != batch:
            raise ObservationError(f"{len(prompt)} prompts for a batch of {batch}")
        obs["text_ids"], obs["text_mask"] = tokenize_prompts(ctx, prompt, s)
    if not obs:
        raise ObservationError("empty observation")
    return obs


def observation_from_batch(cfg: PolicyConfig, batch: dict) -> dict:
    """A `mint_jax.data.Loader` batch -> the policy's observation (language from `language`)."""
    lang = batch.get("language") if cfg.context.text != "none" else None
    return make_observation(
        cfg, images=batch.get("images"), image_masks=batch.get("image_masks"), state=batch.get("state"), prompt=lang
    )


def dummy_observation(pcfg: PolicyConfig, batch: int = 1) -> dict:
    """Zeros with the observation's shapes (for init / eval_shape)."""
    ctx = pcfg.context
    obs = {}
    if ctx.vision != "none":
        h, w = ctx.image_size
        obs["images"] = {c: np.zeros((batch, h, w, 3), np.uint8) for c in ctx.cameras}
        obs["image_masks"] = {c: np.ones((batch,), bool) for c in ctx.cameras}
    if ctx.state_dim:
        obs["state"] = np.zeros((batch, ctx.state_dim), np.float32)
    if ctx.text != "none":
        obs["text_ids"] = np.zeros((batch, ctx.max_text_len), np.int32)
        obs["text_mask"] = np.ones((batch, ctx.max_text_len), bool)
    return obs
