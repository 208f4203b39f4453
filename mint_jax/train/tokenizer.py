"""SDAT tokenizer training (`mint train tokenizer`): jitted step, model EMA, orbax checkpoints.

    cfg = mint_jax.configs.tokenizer.get_preset("sdat_libero")            # TokenizerTrainConfig
    summary = train(cfg, "runs/sdat_libero")                     # or resume=True / overwrite=True

One step (`make_train_step`), on a batch of normalised action chunks a (B, H, D):

    out = SDAT(a, train=True, dropout rng);   L, terms = sdat_loss(out, a)
    g = dL/dparams -> clip (global norm) -> AdamW(schedule) -> params
    paper codebook mode: codebook <- ema.update(state, out)   (the codebook is masked out of the
                         optimizer: no Adam moments, no weight decay, no clipping share)
    p_ema <- d p_ema + (1 - d) p                              (optim.model_ema_decay)

Train state (a pytree of arrays): step, params, opt_state, ema_params, rng (raw uint32 key) and, in
paper mode, codebook_ema (`tokenizer/ema.py` statistics).

Workdir layout:

    WORKDIR/config.json           the full TokenizerTrainConfig of the (latest) run
    WORKDIR/norm_stats.json       action/state statistics the data were normalised with (openpi layout)
    WORKDIR/checkpoints/<step>/   orbax: `params` = the model-EMA parameters (what inference loads:
                                  `load_tokenizer(WORKDIR)` / `Tokenizer.load(WORKDIR)`), `train_state`
                                  (raw params, optimizer state, rng, step, codebook EMA; for --resume),
                                  `assets` (sdat_config, norm_stats, source)
    WORKDIR/metrics.jsonl, tb/    per-interval metrics (JSON lines, TensorBoard)
    WORKDIR/eval/                 metrics.json + PNGs on held chunks after training

Multi-device: the batch is split over a 1-D `data` mesh of every device of every process and the state
is replicated (the codebook-EMA sums are global under jit); `train/lifecycle.py` runs the rest (resume,
config.json, logs, checkpoints, summary).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mint_jax.files import atomic_write_text
from mint_jax.tokenizer import ema
from mint_jax.tokenizer import metrics as tm
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.layers import training_impl
from mint_jax.tokenizer.losses import sdat_loss
from mint_jax.tokenizer.metrics import encode_partials_fn
from mint_jax.tokenizer.model import SDAT
from mint_jax.train import lifecycle
from mint_jax.train.common import Struct as _Struct
from mint_jax.train.common import TrainError, donate_state, is_primary, keep_if_finite, mesh_put
from mint_jax.train.common import struct_of as _struct
from mint_jax.train.config import OptimConfig, TokenizerTrainConfig
from mint_jax.train.norm_stats import norm_stats_asset, run_norm_stats
from mint_jax.train.optim import apply_updates, ema_update, learning_rate, make_optimizer, model_ema_decay

ITEMS = ("params", "train_state", "assets")


# ------------------------------------------------------------------------------ state and step
def codebook_frozen(params) -> dict:
    """Pytree of bools: True at quantizer/embedding (the paper-mode EMA codebook)."""

    def is_cb(path, _):
        keys = [getattr(k, "key", None) for k in path]
        return keys[-2:] == ["quantizer", "embedding"]

    return jax.tree_util.tree_map_with_path(is_cb, params)


@functools.lru_cache(maxsize=8)
def _optimizer(sdat: SDATConfig, optim: OptimConfig, params_struct):

    frozen = None
    if sdat.codebook_mode == "paper":
        frozen = codebook_frozen(params_struct.unflatten())
    return make_optimizer(optim, frozen=frozen)


def _init_fn(sdat: SDATConfig, batch: int):
    """Jitted key -> initial params. The codebook mode and its EMA settings do not change the
    parameter tree or its init, so both modes share one compiled init."""
    return _init_fn_cached(
        dataclasses.replace(sdat, codebook_mode="reference", ema_decay=0.99, ema_eps=1e-5, dead_code_threshold=0.0),
        batch,
    )


@functools.lru_cache(maxsize=8)
def _init_fn_cached(sdat: SDATConfig, batch: int):

    model = SDAT(sdat)
    dummy = jnp.zeros((batch, sdat.horizon, sdat.action_dim), jnp.float32)
    return jax.jit(lambda key: model.init(key, dummy)["params"])


def init_train_state(cfg: TokenizerTrainConfig, *, abstract: bool = False):
    """The step-0 train state (or its `jax.eval_shape` skeleton, for restoring)."""

    def build():
        key = jax.random.PRNGKey(cfg.seed)
        init_key, train_key = jax.random.split(key)
        params = _init_fn(cfg.sdat, 1)(init_key)
        return params, train_key

    if abstract:
        params, train_key = jax.eval_shape(build)
    else:
        params, train_key = build()
    tx = _optimizer(cfg.sdat, cfg.optim, _struct(params))

    def rest(params):
        state = {
            "step": jnp.zeros((), jnp.int32),
            "params": params,
            "opt_state": tx.init(params),
            "ema_params": jax.tree_util.tree_map(jnp.array, params),
        }
        if cfg.sdat.codebook_mode == "paper":
            # a copy: the state's leaves must be distinct buffers (the step donates them)
            state["codebook_ema"] = ema.init_state(cfg.sdat, jnp.array(params["quantizer"]["embedding"], copy=True))
        return state

    state = jax.eval_shape(rest, params) if abstract else rest(params)
    state["rng"] = train_key
    return state


def _usage(cfg: SDATConfig, idx_list) -> dict:

    out, pooled = {}, jnp.zeros((cfg.codebook_size,), jnp.float32)
    for k, idx in enumerate(idx_list):
        c = jnp.zeros((cfg.codebook_size,), jnp.float32).at[idx.reshape(-1)].add(1.0)
        out[f"usage_s{k + 1}"] = jnp.mean(c > 0)
        pooled = pooled + c
    out["usage_all"] = jnp.mean(pooled > 0)
    p = pooled / jnp.sum(pooled)
    out["perplexity_all"] = jnp.exp(-jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0)))
    return out


@functools.lru_cache(maxsize=8)
def make_train_step(sdat: SDATConfig, optim: OptimConfig, params_struct: _Struct, donate: bool = False):
    """Jitted (state, actions (B, H, D), total_steps) -> (state, metrics of scalars). Cached per
    configuration (total_steps is traced), so a resumed run in the same process does not compile
    again. The model computes with `layers.training_impl()` (block-diagonal dense convs: faster on every backend)."""

    model = SDAT(sdat, impl=training_impl())
    tx = _optimizer(sdat, optim, params_struct)
    paper = sdat.codebook_mode == "paper"

    def step(state, actions, total_steps):
        rng, drop_key, ema_key = jax.random.split(state["rng"], 3)
        # Dropout masks come from an 'rbg' key (XLA's RngBitGenerator): far cheaper to compile and
        # run than threefry for a dozen dropout layers; the state's key stays threefry (portable).
        drop_key = jax.random.wrap_key_data(jax.random.bits(drop_key, (4,), jnp.uint32), impl="rbg")

        def loss_fn(params):
            out = model.apply({"params": params}, actions, train=True, rngs={"dropout": drop_key})
            total, terms = sdat_loss(sdat, out, actions)
            return total, (terms, out)

        (_, (terms, out)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        direction, opt_state = tx.update(grads, state["opt_state"], state["params"])
        lr = learning_rate(optim, state["step"], total_steps)
        params = apply_updates(state["params"], direction, lr)
        new = {"step": state["step"] + 1, "opt_state": opt_state, "rng": rng}
        if paper:
            cb, new["codebook_ema"] = ema.update(
                sdat, state["codebook_ema"], params["quantizer"]["embedding"], out, ema_key
            )
            params = {**params, "quantizer": {**params["quantizer"], "embedding": cb}}
        decay = model_ema_decay(optim, state["step"])
        new["params"] = params
        new["ema_params"] = ema_update(state["ema_params"], params, decay)
        metrics = {k: v.astype(jnp.float32) for k, v in terms.items()}
        metrics["grad_norm"] = optax.global_norm(grads)
        new, metrics["nonfinite"] = keep_if_finite(state, new, metrics["total"], metrics["grad_norm"])
        metrics["lr"] = lr
        metrics["model_ema"] = decay
        metrics.update(_usage(sdat, out["idx"]))
        return new, metrics

    return jax.jit(step, donate_argnums=(0,) if donate else ())


# ------------------------------------------------------------------------------ evaluation
def eval_chunks(cfg: TokenizerTrainConfig, stats, n: int) -> np.ndarray:
    """The first `n` chunks of a deterministic (unshuffled, single) pass over the training data."""

    dcfg = cfg.data.replace(actions_only=True, shuffle=False, repeat=False, batch_size=min(n, 256))
    # every process reads the same whole pass (the evaluation is the same everywhere)
    from mint_jax.data.pipeline import Loader  # TensorFlow: only where batches are read

    loader = Loader(dcfg, process_index=0, process_count=1, norm_stats=[stats] * len(dcfg.datasets))
    out, have = [], 0
    for batch in loader:
        out.append(batch["actions"])
        have += len(batch["actions"])
        if have >= n:
            break
    if not out:
        raise TrainError("no chunks for evaluation: the data stream is empty")
    return np.concatenate(out)[:n]


def tokenize_partials(sdat: SDATConfig, params, actions, batch_size: int = 512):
    """(idx, partials) as numpy for every chunk, in fixed-size jitted batches (the last one padded)."""

    n = len(actions)
    bs = min(batch_size, n)

    fwd = encode_partials_fn(sdat)
    idx, parts = [], []
    for i in range(0, n, bs):
        chunk = actions[i : i + bs]
        m = len(chunk)
        if m < bs:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], bs - m, axis=0)])
        ix, px = jax.device_get(fwd(params, chunk))
        idx.append([np.asarray(x)[:m] for x in ix])
        parts.append([np.asarray(x)[:m] for x in px])
    cat = lambda lists: [np.concatenate(z) for z in zip(*lists)]  # noqa: E731
    return cat(idx), cat(parts)


def evaluate_run(cfg: TokenizerTrainConfig, params, stats, wd: pathlib.Path) -> dict:
    """eval/metrics.json (the layout of `tokenizer.metrics.evaluate`) + reconstruction and
    band-energy PNGs, with `tokenizer/metrics.py`."""
    actions = eval_chunks(cfg, stats, cfg.eval_chunks)
    idx, parts = tokenize_partials(cfg.sdat, params, actions)
    m = {
        "num_chunks": int(len(actions)),
        "scales": [int(s) for s in cfg.sdat.scales],
        "codebook": tm.codebook_stats(idx, cfg.sdat.codebook_size),
        "reconstruction": tm.scale_errors(cfg.sdat, parts, actions),
        "spectral": tm.band_energy(cfg.sdat, parts, actions),
    }
    out = wd / "eval"
    out.mkdir(exist_ok=True)
    atomic_write_text(out / "metrics.json", json.dumps(m, indent=2))
    tm.plot_reconstructions(out / "reconstructions.png", cfg.sdat, actions, parts)
    tm.plot_band_energy(out / "band_energy.png", m)
    return m


# ------------------------------------------------------------------------------ the run
class _Run(lifecycle.Trainer):
    """The tokenizer's parts of the shared life cycle (`train/lifecycle.py`)."""

    kind, section, items = "tokenizer", "sdat", ITEMS

    def __init__(self, cfg: TokenizerTrainConfig, progress: bool):
        self.cfg, self.progress = cfg, progress
        self.put_state, self.put_batch = mesh_put("tokenizer training")

    def section_config(self):
        return self.cfg.sdat.to_dict()

    def norm_stats(self, resumed):
        self.stats, _ = run_norm_stats(self.cfg.data, resumed, progress=self.progress)
        self.stats_asset = norm_stats_asset(self.cfg.data, self.stats)
        return self.stats

    def abstract_state(self):
        return init_train_state(self.cfg, abstract=True)

    def init_state(self):
        return self.put_state(init_train_state(self.cfg))

    def prepare(self, state):
        step_fn = make_train_step(self.cfg.sdat, self.cfg.optim, _struct(state["params"]), donate=donate_state())
        total = np.int32(self.cfg.steps)

        def one_step(state, batch):
            return *step_fn(state, self.put_batch(batch["actions"]), total), len(batch["actions"])

        return one_step

    def data_config(self):
        return self.cfg.data.replace(actions_only=True)

    def assets(self, step):
        cfg = self.cfg
        return {
            "sdat_config": cfg.sdat.to_dict(),
            "norm_stats": self.stats_asset,
            "source": {
                "kind": "mint train tokenizer",
                "preset": cfg.name,
                "step": step,
                "params": "model EMA",
                "config": cfg.to_dict(),
            },
        }

    def finished(self, workdir):
        return not self.cfg.eval_chunks or (workdir / "eval" / "metrics.json").exists()

    def finish(self, state, step, workdir, preempted):
        if not self.cfg.eval_chunks or preempted or not is_primary():
            return {}
        m = evaluate_run(self.cfg, jax.device_get(state["ema_params"]), self.stats, workdir)
        mse, ex = m["reconstruction"]["mse"], m["reconstruction"].get("explained_per_dim", {})
        per_scale = " ".join(f"{v:.4g}" for v in mse)
        explained = " ".join(f"{k} {v[-1]:.2f}" for k, v in ex.items() if v is not None)
        print(
            f"mint: eval on {m['num_chunks']} chunks: partial-reconstruction MSE per scale {per_scale}; "
            f"variance explained per dim (all scales) {explained} -> {workdir / 'eval'}"
        )
        return {"eval_mse_per_scale": mse}


def train(
    cfg: TokenizerTrainConfig,
    workdir,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    wandb: str | None = None,
) -> dict:
    """Train (or continue) `cfg` in `workdir`; returns a summary dict (steps, last logged metrics,
    throughput, paths). See the module docstring for what is written where."""
    return lifecycle.run(
        _Run(cfg, progress), workdir, resume=resume, overwrite=overwrite, progress=progress, wandb=wandb
    )
