"""Optimizer, learning-rate schedule, gradient clipping and model EMA for the training loops.

    tx = make_optimizer(cfg, frozen=labels)        # optax: clip -> AdamW direction, masked
    d, opt_state = tx.update(grads, opt_state, params)
    params = apply_updates(params, d, learning_rate(cfg, step, total_steps))
    ema = ema_update(ema_params, params, model_ema_decay(cfg, step))

Schedules (`OptimConfig.schedule`), with base rate `lr`, W = `warmup_steps`, T = total steps:

    'constant'       lr
    'warmup_cosine'  linear from `warmup_start_factor`*lr to lr over W steps, then a cosine from lr
                     down to `final_lr_factor`*lr at the last step T-1 (the released SDAT trainer:
                     0.005, 0.3, W = one epoch)

Model EMA: p_ema <- d p_ema + (1 - d) p after every step, with d = `model_ema` or, with
`model_ema_warmup`, d_g = min(model_ema, (g//2 + 1) / (g//2 + 10)) at step g (0-based; the released
trainer's ramp, so early EMA weights are not dominated by the random init).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from mint_jax.train.config import OptimConfig


def learning_rate(cfg: OptimConfig, step, total_steps):
    """The rate of 0-based `step` in a run of `total_steps` (both may be traced: a run resumed with a
    different --steps reuses the compiled step)."""
    step = jnp.asarray(step, jnp.float32)
    if cfg.schedule == "constant":
        return jnp.full_like(step, cfg.lr)
    total = jnp.asarray(total_steps, jnp.float32)
    warm = jnp.minimum(jnp.float32(cfg.warmup_steps), jnp.maximum(total - 1.0, 0.0))
    decay = jnp.maximum(total - 1.0 - warm, 1.0)  # steps from the end of warmup to the last step
    w = jnp.clip(step / jnp.maximum(warm, 1.0), 0.0, 1.0)
    warm_lr = cfg.lr * (cfg.warmup_start_factor + (1.0 - cfg.warmup_start_factor) * w)
    t = jnp.clip((step - warm) / decay, 0.0, 1.0)
    cos_lr = cfg.lr * (cfg.final_lr_factor + (1.0 - cfg.final_lr_factor) * 0.5 * (1.0 + jnp.cos(jnp.pi * t)))
    return jnp.where(step < warm, warm_lr, cos_lr)


def make_optimizer(cfg: OptimConfig, *, frozen=None) -> optax.GradientTransformation:
    """Global-norm clipping, then AdamW *without* its rate: the update is the AdamW direction
    (Adam moments + decoupled weight decay on every trained leaf), and the step multiplies it by
    `-learning_rate(...)` -- the same as optax.adamw(schedule) but with the schedule outside.

    `frozen`: an optional pytree of bools shaped like the params; True leaves get a zero update and
    no optimizer state (e.g. the EMA-updated codebook in `paper` codebook mode). Clipping sees only
    the trained leaves."""
    parts = []
    if cfg.grad_clip > 0:
        parts.append(optax.clip_by_global_norm(cfg.grad_clip))
    parts.append(optax.scale_by_adam(b1=cfg.b1, b2=cfg.b2, eps=cfg.eps))
    if cfg.weight_decay > 0:
        parts.append(optax.add_decayed_weights(cfg.weight_decay))
    tx = optax.chain(*parts)
    if frozen is None:
        return tx
    labels = jax.tree_util.tree_map(lambda f: "frozen" if f else "train", frozen)
    return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()}, labels)


def apply_updates(params, direction, lr):
    """params - lr * direction (the AdamW step with rate `lr`)."""
    return jax.tree_util.tree_map(lambda p, u: p - (lr * u).astype(p.dtype), params, direction)


def model_ema_decay(cfg: OptimConfig, step):
    """Decay applied after 0-based step `step` (see the module docstring)."""
    if not cfg.model_ema_warmup:
        return jnp.asarray(cfg.model_ema, jnp.float32)
    half = jnp.asarray(step // 2, jnp.float32)
    return jnp.minimum(jnp.float32(cfg.model_ema), (half + 1.0) / (half + 10.0))


def ema_update(ema_params, params, decay):
    return jax.tree_util.tree_map(lambda e, p: decay * e + (1.0 - decay) * p.astype(e.dtype), ema_params, params)
