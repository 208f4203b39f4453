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

Multi-device: on one host with several devices the batch is split over a 1-D `data` mesh and the
state is replicated (the codebook-EMA sums are global under jit). Multi-host runs are not handled
yet (an error says so).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import time

import numpy as np

from mint_jax.data.config import DataConfig
from mint_jax.errors import ConfigError
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.train.common import Struct as _Struct
from mint_jax.train.common import (
    TrainError,
    data_position_dir,
    is_primary,
    keep_if_finite,
    mesh_put,
    prepare_workdir_all,
    restore_train_state,
    resume_data_position,
    run_loop,
    save_data_position,
    save_train_state,
)
from mint_jax.train.common import struct_of as _struct
from mint_jax.train.config import OptimConfig, TokenizerTrainConfig
from mint_jax.data.dataset import open_dataset
from mint_jax.data.normalize import NormStats
from mint_jax.data.stats import compute_norm_stats
import jax
from mint_jax.train.optim import make_optimizer
import jax.numpy as jnp
from mint_jax.tokenizer.model import SDAT
from mint_jax.tokenizer import ema
import optax
from mint_jax.tokenizer.losses import sdat_loss
from mint_jax.train.optim import apply_updates, ema_update, learning_rate, model_ema_decay
from mint_jax.tokenizer.checkpoint import manager
from mint_jax.data import Loader
from mint_jax.tokenizer.metrics import encode_partials_fn
from mint_jax.data.normalize import atomic_write_text
from mint_jax.tokenizer import metrics as tm
from mint_jax.train.logging import TrainLogger

ITEMS = ("params", "train_state", "assets")


# ------------------------------------------------------------------------------ normalisation
def resolve_norm_stats(cfg: TokenizerTrainConfig, workdir: pathlib.Path | None = None, *, progress=True):
    """One NormStats for every dataset of the mixture (or None with normalization 'none').

    Order: `WORKDIR/norm_stats.json` when resuming, else the specs' `norm_stats` file (all specs must
    name the same one, or none), else statistics computed now over all the datasets together."""

    if cfg.data.normalization == "none":
        return None
    if workdir is not None and (workdir / "norm_stats.json").exists():
        return NormStats.load(workdir / "norm_stats.json")
    files = {s.norm_stats for s in cfg.data.datasets}
    if len(files) > 1:
        raise ConfigError(f"the datasets name different norm_stats files {sorted(map(str, files))}: a tokenizer "
                          "is trained on one normalisation; compute joint statistics with `mint data stats "
                          "--dataset A --dataset B --out FILE` and pass --norm-stats FILE")
    (path,) = files
    if path:
        return NormStats.load(path)
    print("mint: computing normalisation statistics over "
          f"{', '.join(s.path for s in cfg.data.datasets)} (precompute with `mint data stats`)")
    return compute_norm_stats([open_dataset(s) for s in cfg.data.datasets], state_min_range=cfg.data.state_min_range,
                              progress=progress)


def norm_stats_asset(cfg: TokenizerTrainConfig, stats) -> dict | None:
    """What the checkpoint's assets record: the mode and the openpi-layout statistics."""
    if stats is None:
        return None
    return {"normalization": cfg.data.normalization, "clip_normalized": cfg.data.clip_normalized,
            "norm_stats": {"actions": stats.actions.to_json(), "state": stats.state.to_json()},
            "metadata": stats.metadata}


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
    return _init_fn_cached(dataclasses.replace(sdat, codebook_mode="reference", ema_decay=0.99, ema_eps=1e-5,
                                               dead_code_threshold=0.0), batch)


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
        state = {"step": jnp.zeros((), jnp.int32), "params": params, "opt_state": tx.init(params),
                 "ema_params": jax.tree_util.tree_map(jnp.array, params)}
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
    again."""


    model = SDAT(sdat)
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
            cb, new["codebook_ema"] = ema.update(sdat, state["codebook_ema"], params["quantizer"]["embedding"],
                                                 out, ema_key)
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


# ------------------------------------------------------------------------------ checkpoints
def _checkpoint_manager(workdir: pathlib.Path, keep: int, create: bool = True):

    return manager(workdir / "checkpoints", max_to_keep=keep, create=create, item_names=ITEMS)


def _save(mgr, state, cfg: TokenizerTrainConfig, stats_asset, *, wait: bool = False):

    step = int(jax.device_get(state["step"]))
    assets = {"sdat_config": cfg.sdat.to_dict(), "norm_stats": stats_asset,
              "source": {"kind": "mint train tokenizer", "preset": cfg.name, "step": step,
                         "params": "model EMA", "config": cfg.to_dict()}}
    return save_train_state(mgr, state, assets, wait=wait)


def _restore(mgr, cfg: TokenizerTrainConfig, step: int):
    return restore_train_state(mgr, init_train_state(cfg, abstract=True), step)


def _check_resume_config(wd: pathlib.Path, cfg: TokenizerTrainConfig):
    p = wd / "config.json"
    if not p.exists():
        return
    old = json.loads(p.read_text()).get("sdat", {})
    new = cfg.sdat.to_dict()
    new = json.loads(json.dumps(new))
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if diff:
        raise ConfigError(f"--resume: the tokenizer config differs from the run in {wd} in {diff}; "
                          "resume with the same preset (or --overwrite to start over)")


# ------------------------------------------------------------------------------ data
def _data_config(cfg: TokenizerTrainConfig, reseed_step: int = 0) -> DataConfig:
    # One stream per (data seed, run seed); its position is saved with every checkpoint and restored on
    # resume (exact). `reseed_step` > 0 only for a checkpoint without a saved position (older runs).
    return cfg.data.replace(actions_only=True, seed=cfg.data.seed + cfg.seed * 1_000_003 + reseed_step)


def eval_chunks(cfg: TokenizerTrainConfig, stats, n: int) -> np.ndarray:
    """The first `n` chunks of a deterministic (unshuffled, single) pass over the training data."""

    dcfg = cfg.data.replace(actions_only=True, shuffle=False, repeat=False, batch_size=min(n, 256))
    # every process reads the same whole pass (the evaluation is the same everywhere)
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
        chunk = actions[i:i + bs]
        m = len(chunk)
        if m < bs:
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], bs - m, axis=0)])
        ix, px = jax.device_get(fwd(params, chunk))
        idx.append([np.asarray(x)[:m] for x in ix])
        parts.append([np.asarray(x)[:m] for x in px])
    cat = lambda lists: [np.concatenate(z) for z in zip(*lists)]  # noqa: E731
    return cat(idx), cat(parts)


def evaluate_run(cfg: TokenizerTrainConfig, params, stats, wd: pathlib.Path) -> dict | None:
    """eval/metrics.json (the layout of `tokenizer.metrics.evaluate`) + reconstruction and
    band-energy PNGs, with `tokenizer/metrics.py`."""
    actions = eval_chunks(cfg, stats, cfg.eval_chunks)
    idx, parts = tokenize_partials(cfg.sdat, params, actions)
    m = {"num_chunks": int(len(actions)), "scales": [int(s) for s in cfg.sdat.scales],
         "codebook": tm.codebook_stats(idx, cfg.sdat.codebook_size),
         "reconstruction": tm.scale_errors(cfg.sdat, parts, actions),
         "spectral": tm.band_energy(cfg.sdat, parts, actions)}
    out = wd / "eval"
    out.mkdir(exist_ok=True)
    atomic_write_text(out / "metrics.json", json.dumps(m, indent=2))
    tm.plot_reconstructions(out / "reconstructions.png", cfg.sdat, actions, parts)
    tm.plot_band_energy(out / "band_energy.png", m)
    return m


# ------------------------------------------------------------------------------ the loop
def train(cfg: TokenizerTrainConfig, workdir, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, wandb: str | None = None) -> dict:
    """Train (or continue) `cfg` in `workdir`; returns a summary dict (steps, last logged metrics,
    throughput, paths). See the module docstring for what is written where."""


    wd = prepare_workdir_all(workdir, resume=resume, overwrite=overwrite)
    put_state, put_batch = mesh_put("tokenizer training")
    mgr = _checkpoint_manager(wd, cfg.keep_checkpoints)
    try:
        start = 0
        if resume:
            _check_resume_config(wd, cfg)
            latest = mgr.latest_step()
            if latest is None:  # e.g. killed before its first checkpoint completed: a requeued job starts over
                print(f"mint: --resume: {wd / 'checkpoints'} holds no complete checkpoint yet; starting at step 0")
                resume = False
        if resume:
            stats = resolve_norm_stats(cfg, wd, progress=progress)
            state = put_state(_restore(mgr, cfg, latest))
            start = int(jax.device_get(state["step"]))
            print(f"mint: resuming {wd} from step {start}")
        else:
            stats = resolve_norm_stats(cfg, None, progress=progress)
        conf = {**cfg.to_dict(), "resumed_from_step": start if resume else None}
        if is_primary():
            atomic_write_text(wd / "config.json", json.dumps(conf, indent=2))
            if stats is not None:
                stats.save(wd / "norm_stats.json")
        stats_asset = norm_stats_asset(cfg, stats)
        if start >= cfg.steps:
            print(f"mint: {wd} is already at step {start} of {cfg.steps}; pass --steps N > {start} to train longer")
            return {"workdir": str(wd), "start_step": start, "step": start, "trained_steps": 0}
        if not resume:
            state = put_state(init_train_state(cfg))

        exact = start == 0 or data_position_dir(wd, start).exists()
        dcfg = _data_config(cfg, 0 if exact else start)
        n_dev = jax.device_count()
        if dcfg.batch_size % n_dev:
            raise ConfigError(f"batch size {dcfg.batch_size} is not divisible by the {n_dev} devices")
        loader = Loader(dcfg, process_index=jax.process_index(), process_count=jax.process_count(),
                        norm_stats=[stats] * len(dcfg.datasets))
        batches = loader.checkpointable()
        if start:
            resume_data_position(wd, start, batches)
        step_fn = make_train_step(cfg.sdat, cfg.optim, _struct(state["params"]), donate=True)
        total = np.int32(cfg.steps)
        log = TrainLogger(wd, total_steps=cfg.steps, start_step=start, log_every=cfg.log_every,
                          progress=progress, writes=is_primary(), wandb=wandb, run_name=f"{cfg.name} {wd.name}",
                          run_config=cfg.to_dict())
        t_start = time.perf_counter()

        def save(state, step, wait=False):
            save_data_position(wd, step, batches, mgr.all_steps())
            return _save(mgr, state, cfg, stats_asset, wait=wait)

        def one_step(state, batch):
            return *step_fn(state, put_batch(batch["actions"]), total), len(batch["actions"])

        try:
            state, step, last, preempted = run_loop(
                state, one_step, batches, start=start, steps=cfg.steps, log=log, checkpoint_every=cfg.checkpoint_every,
                on_nonfinite=cfg.optim.on_nonfinite, save=save)
        finally:
            tput = log.throughput()
            log.close()
            mgr.wait_until_finished()
        elapsed = time.perf_counter() - t_start
        summary = {"workdir": str(wd), "start_step": start, "step": step, "trained_steps": step - start,
                   "last": last, "chunks_per_s": tput, "seconds": elapsed,
                   "checkpoint": str(wd / "checkpoints" / str(step)), "preempted": preempted}
        if cfg.eval_chunks and not preempted and is_primary():
            m = evaluate_run(cfg, jax.device_get(state["ema_params"]), stats, wd)
            if m is not None:
                mse = m["reconstruction"]["mse"]
                summary["eval_mse_per_scale"] = mse
                ex = m["reconstruction"].get("explained_per_dim", {})
                print("mint: eval on %d chunks: partial-reconstruction MSE per scale %s; variance explained "
                      "per dim (all scales) %s -> %s"
                      % (m["num_chunks"], " ".join(f"{v:.4g}" for v in mse),
                         " ".join(f"{k} {v[-1]:.2f}" for k, v in ex.items() if v is not None), wd / "eval"))
        return summary
    finally:
        mgr.close()
