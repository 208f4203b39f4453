"""Policy training (`mint train policy`): SDAT-token cross-entropy, EMA params, orbax checkpoints.

    cfg = mint_jax.configs.policy.get_preset("mint30m_libero")           # PolicyTrainConfig
    summary = train(cfg, "runs/mint30m", tokenizer="runs/sdat_libero")

One step (`make_train_step`), on a batch of observations + normalised action chunks a (B, H, 7):

    idx_1..K = SDAT.encode(a)                 (frozen tokenizer, inside the step)
    in_2..K  = SDAT.teacher_forcing_inputs(idx)
    logits   = policy(augment(obs), in_2..K)  (B, L, V), one masked full pass
    loss     = CE(logits, idx) (label smoothing optional), mean over the L tokens, then the batch
    g -> clip -> AdamW(schedule) -> params;  p_ema <- d p_ema + (1 - d) p

Logged: loss (`total`), teacher-forced token accuracy per scale (`acc_s1..K`, `acc_all`),
grad norm, lr; every `eval_every` steps and at the end, on a fixed held batch with the EMA params and
greedy scale-by-scale decoding: token accuracy per scale (`eval_acc_s*`) and the decoded action error
(`eval_action_mse`, normalised units, continuous dims; `eval_gripper_acc`).

Frozen parts (a BERT text encoder) are in the parameter tree but get no update and no optimizer state.

Workdir layout:

    WORKDIR/config.json           the full PolicyTrainConfig
    WORKDIR/norm_stats.json       the run's statistics actions/state were normalised with (`train/norm_stats.py`)
    WORKDIR/checkpoints/<step>/   orbax items: `params` (EMA policy params: what inference loads),
                                  `tokenizer` (the frozen SDAT params), `train_state` (for --resume),
                                  `assets` (policy_config, sdat_config, norm_stats, source)
    WORKDIR/metrics.jsonl, tb/    logs;  WORKDIR/eval/  metrics.json + actions.png after training
"""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mint_jax import sharding as sh
from mint_jax.data.normalize import stats_from_asset
from mint_jax.errors import ConfigError
from mint_jax.files import atomic_write_text, figure, save_figure
from mint_jax.policy.api import load_policy
from mint_jax.policy.config import PolicyConfig
from mint_jax.policy.decode import GREEDY, generate
from mint_jax.policy.frozen_tokenizer import check_tokenizer, load_frozen_tokenizer
from mint_jax.policy.model import build_policy
from mint_jax.policy.observation import observation_from_batch
from mint_jax.policy.weights import FreshInit, MintCheckpoint, init_policy_params, weight_loader
from mint_jax.tokenizer.api import raw_to_actions
from mint_jax.tokenizer.model import SDAT
from mint_jax.train import flops as fl
from mint_jax.train import lifecycle
from mint_jax.train.common import (
    Struct,
    TrainError,
    donate_state,
    host_to_global,
    is_primary,
    keep_if_finite,
    mesh_put,
    rows_to_global,
    struct_of,
)
from mint_jax.train.config import OptimConfig, PolicyTrainConfig
from mint_jax.train.norm_stats import norm_stats_asset, run_norm_stats
from mint_jax.train.optim import (
    apply_updates,
    ema_update,
    learning_rate,
    make_optimizer,
    model_ema_decay,
)

ITEMS = ("params", "tokenizer", "train_state", "assets")
FROZEN_MODULES = ("text_encoder", "vision_encoder", "dinov2_encoder")  # pretrained encoders: no gradient updates


# ------------------------------------------------------------------------------ tokenizer
# ------------------------------------------------------------------------------ model pieces
def frozen_labels(params, freeze: str = "none") -> dict:
    """Pytree of bools: True where a parameter gets no update and no optimizer state: MINT-30M's pretrained
    encoders always; MINT-4B's SigLIP (`freeze='vision'`) or SigLIP + the PaliGemma LLM, i.e. every
    `PaliGemma/llm` leaf of expert 0 (`freeze='backbone'`: only the `_1` expert and MINT's heads train)."""

    def is_frozen(path, _):
        keys = [getattr(k, "key", None) for k in path]
        if any(k in FROZEN_MODULES for k in keys):
            return True
        if keys[:1] != ["PaliGemma"] or freeze == "none":
            return False
        if keys[1:2] == ["img"]:
            return True
        return freeze == "backbone" and not any(str(k).endswith("_1") for k in keys[2:])

    return jax.tree_util.tree_map_with_path(is_frozen, params)


@functools.lru_cache(maxsize=8)
def _optimizer(optim: OptimConfig, params_struct: Struct, freeze: str = "none"):

    labels = frozen_labels(params_struct.unflatten(), freeze)

    return make_optimizer(optim, frozen=labels if any(jax.tree.leaves(labels)) else None)


def _weight_loader(cfg: PolicyTrainConfig):
    return weight_loader(openpi=cfg.init_from_openpi, expert=cfg.expert_from_openpi, mint=cfg.init_from)


def init_train_state(cfg: PolicyTrainConfig, *, abstract: bool = False):

    def build(load_pretrained=True):
        init_key, train_key = jax.random.split(jax.random.PRNGKey(cfg.seed))
        if not load_pretrained:
            return init_policy_params(cfg.policy, init_key, load_pretrained=False), train_key
        loader = _weight_loader(cfg)
        params = loader.load(cfg.policy, init_key)
        if not isinstance(loader, FreshInit):
            print(f"mint: initial weights: {loader.describe()}")
        return params, train_key

    params, train_key = jax.eval_shape(lambda: build(False)) if abstract else build()
    tx = _optimizer(cfg.optim, struct_of(params), cfg.policy.freeze)

    def rest(params):
        state = {"step": jnp.zeros((), jnp.int32), "params": params, "opt_state": tx.init(params)}
        if cfg.optim.model_ema > 0:  # model_ema 0: no EMA copy (MINT-4B: 13 GB of float32 saved)
            state["ema_params"] = jax.tree_util.tree_map(jnp.array, params)
        return state

    state = jax.eval_shape(rest, params) if abstract else rest(params)
    state["rng"] = train_key
    return state


def num_params(params, trainable_only: bool = True, freeze: str = "none") -> int:

    labels = frozen_labels(params, freeze)
    return int(
        sum(x.size for x, f in zip(jax.tree.leaves(params), jax.tree.leaves(labels)) if not (trainable_only and f))
    )


# ------------------------------------------------------------------------------ augmentation
def augment_images(images: dict, key, *, max_shift_frac: float = 1 / 16, jitter: float = 0.1):
    """Per-example random shift (edge-padded crop, up to `max_shift_frac` of the size) and
    brightness/contrast jitter (+-`jitter`), the same draw for every camera of an example."""

    cams = sorted(images)
    b, h, w, _ = images[cams[0]].shape
    ph, pw = max(1, int(h * max_shift_frac)), max(1, int(w * max_shift_frac))
    k1, k2, k3 = jax.random.split(key, 3)
    dy = jax.random.randint(k1, (b,), 0, 2 * ph + 1)
    dx = jax.random.randint(k2, (b,), 0, 2 * pw + 1)
    bc = jax.random.uniform(k3, (b, 2), minval=-jitter, maxval=jitter)

    def one(img, y, x, c):
        p = jnp.pad(img.astype(jnp.float32), ((ph, ph), (pw, pw), (0, 0)), mode="edge")
        p = jax.lax.dynamic_slice(p, (y, x, 0), (h, w, 3))
        mean = p.mean()
        p = (p - mean) * (1.0 + c[1]) + mean + 255.0 * c[0]
        return jnp.clip(jnp.round(p), 0, 255).astype(jnp.uint8)

    return {c: jax.vmap(one)(images[c], dy, dx, bc) for c in cams}


# ------------------------------------------------------------------------------ step
def token_targets(sdat, tok_params, actions):
    """Frozen SDAT: (targets (B, L) int32, teacher-forcing inputs (B, L - n_1, Z))."""

    tp = {"params": jax.lax.stop_gradient(tok_params)}
    idx = sdat.apply(tp, actions, method=SDAT.encode)
    if len(idx) > 1:
        tf_in = sdat.apply(tp, idx, method=SDAT.teacher_forcing_inputs)
    else:
        tf_in = jnp.zeros((actions.shape[0], 0, sdat.cfg.code_dim), jnp.float32)
    return jnp.concatenate(idx, axis=1), jax.lax.stop_gradient(tf_in)


def cross_entropy(logits_BLV, targets_BL, label_smoothing: float = 0.0):

    v = logits_BLV.shape[-1]
    onehot = jax.nn.one_hot(targets_BL, v, dtype=jnp.float32)
    if label_smoothing:
        onehot = onehot * (1.0 - label_smoothing) + label_smoothing / v
    logp = jax.nn.log_softmax(logits_BLV.astype(jnp.float32), axis=-1)
    return -jnp.sum(onehot * logp, axis=-1).mean(axis=1).mean()


def scale_accuracy(pred_BL, targets_BL, scales) -> dict:

    out, off = {}, 0
    hit = (pred_BL == targets_BL).astype(jnp.float32)
    for k, n in enumerate(scales):
        out[f"acc_s{k + 1}"] = hit[:, off : off + n].mean()
        off += n
    out["acc_all"] = hit.mean()
    return out


@functools.lru_cache(maxsize=8)
def make_train_step(
    pcfg: PolicyConfig, scfg, optim: OptimConfig, params_struct: Struct, augment: bool, donate: bool = False
):
    """Jitted (state, tok_params, obs, actions, total_steps) -> (state, metrics)."""

    step = train_step_fn(pcfg, scfg, optim, params_struct, augment)
    return jax.jit(step, donate_argnums=(0,) if donate else ())


def train_step_fn(pcfg: PolicyConfig, scfg, optim: OptimConfig, params_struct: Struct, augment: bool):
    """The pure step (state, tok_params, obs, actions, total_steps) -> (state, metrics), to jit with
    explicit shardings (`sharding.jit_train_step`) or plainly (`make_train_step`)."""

    policy, sdat = build_policy(pcfg), SDAT(scfg)
    tx = _optimizer(optim, params_struct, pcfg.freeze)

    def step(state, tok_params, obs, actions, total_steps):
        rng, drop_key, aug_key = jax.random.split(state["rng"], 3)
        targets, tf_in = token_targets(sdat, tok_params, actions)
        if augment and "images" in obs:
            obs = {**obs, "images": augment_images(obs["images"], aug_key)}

        def loss_fn(params):
            logits, _ = policy.apply({"params": params}, obs, tf_in, train=True, rngs={"dropout": drop_key})
            return cross_entropy(logits, targets, pcfg.label_smoothing), logits

        (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        direction, opt_state = tx.update(grads, state["opt_state"], state["params"])
        lr = learning_rate(optim, state["step"], total_steps)
        params = apply_updates(state["params"], direction, lr)
        decay = model_ema_decay(optim, state["step"])
        new = {"step": state["step"] + 1, "params": params, "opt_state": opt_state, "rng": rng}
        if "ema_params" in state:
            new["ema_params"] = ema_update(state["ema_params"], params, decay)
        metrics = {"total": loss, "grad_norm": optax.global_norm(grads), "lr": lr}
        new, metrics["nonfinite"] = keep_if_finite(state, new, loss, metrics["grad_norm"])
        metrics.update(scale_accuracy(jnp.argmax(logits, -1), targets, pcfg.scales))
        return new, metrics

    return step


@functools.lru_cache(maxsize=8)
def make_eval_fn(pcfg: PolicyConfig, scfg):
    """Jitted (params, tok_params, obs, actions) -> metrics and predicted actions, greedy decoding."""

    policy, sdat = build_policy(pcfg), SDAT(scfg)
    lay = scfg.layout

    def fn(params, tok_params, obs, actions):
        targets, _ = token_targets(sdat, tok_params, actions)
        out = generate(
            policy, sdat, {"policy": params, "tokenizer": tok_params}, obs, jax.random.PRNGKey(0), sampling=GREEDY
        )
        pred = jnp.concatenate(out["idx"], axis=1)
        m = {f"eval_{k}": v for k, v in scale_accuracy(pred, targets, pcfg.scales).items()}
        cont = jnp.asarray(lay.continuous_dims)
        # compare with the tokenizer's own reconstruction too: the policy cannot beat it
        recon = raw_to_actions(
            scfg,
            sdat.apply(
                {"params": tok_params}, [targets[:, a:b] for a, b in _bounds(pcfg.scales)], method=SDAT.decode_indices
            ),
        )
        m["eval_action_mse"] = jnp.mean(jnp.square(out["actions"][..., cont] - actions[..., cont]))
        m["eval_tokenizer_mse"] = jnp.mean(jnp.square(recon[..., cont] - actions[..., cont]))
        if lay.grippers:
            g = jnp.asarray(lay.grippers)
            thr = lay.gripper_threshold
            m["eval_gripper_acc"] = jnp.mean((out["actions"][..., g] > thr) == (actions[..., g] > thr))
        m["eval_confidence"] = out["confidence"].mean()
        return m, out["actions"]

    return jax.jit(fn)


def _bounds(scales):
    b = np.cumsum((0,) + tuple(scales))
    return list(zip(b[:-1], b[1:]))


# ------------------------------------------------------------------------------ eval pieces
def held_batch(cfg: PolicyTrainConfig, stats, n: int) -> dict:
    """The first `n` frames of an unshuffled single pass (the fixed evaluation batch)."""

    dcfg = cfg.data.replace(shuffle=False, repeat=False, batch_size=n)
    # every process reads the same whole pass (the evaluation is the same everywhere)
    from mint_jax.data.pipeline import Loader  # TensorFlow: only where batches are read

    loader = Loader(dcfg, process_index=0, process_count=1, norm_stats=[stats] * len(dcfg.datasets))
    for batch in loader:
        return batch
    raise TrainError("no frames for evaluation: the data stream is empty")


def plot_actions(path, true_BHA, pred_BHA, n: int = 4):
    """Held chunks: data vs the greedy decode, one column per action dim that varies in the data."""
    n = min(n, len(true_BHA))
    true_BHA, pred_BHA = np.asarray(true_BHA), np.asarray(pred_BHA)
    dims = [d for d in range(true_BHA.shape[-1]) if np.ptp(true_BHA[..., d]) > 1e-6] or [0]
    skipped = true_BHA.shape[-1] - len(dims)
    fig = figure(2.2 * len(dims), 1.8 * n)
    axes = fig.subplots(n, len(dims), squeeze=False)
    for i in range(n):
        for c, d in enumerate(dims):
            ax = axes[i, c]
            ax.plot(true_BHA[i, :, d], "k-", lw=1.2, label="data")
            ax.plot(pred_BHA[i, :, d], "r--", lw=1.2, label="policy")
            ax.tick_params(labelsize=6)
            ax.ticklabel_format(axis="y", useOffset=False)
            if i == 0:
                ax.set_title(f"dim {d}", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    note = f"; {skipped} dims constant in the data not shown" if skipped else ""
    fig.suptitle(f"held chunks: data (black) vs greedy policy decode (red), normalised units{note}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


# ------------------------------------------------------------------------------ FSDP placement
class FsdpPlacement:
    """The (data, fsdp) mesh over every device of every process and everything placed on it: state
    shardings from the abstract train state, batches split over both axes, the sharded init and the
    sharded train step. `fsdp=-1` shards over one host's devices (the parameter all-gathers stay inside
    a host; only the gradient reduction crosses hosts); `fsdp=N` over N devices, which may span hosts."""

    def __init__(self, cfg: PolicyTrainConfig):

        fsdp = jax.local_device_count() if cfg.fsdp == -1 else cfg.fsdp
        self.mesh = sh.make_mesh(data=-1, fsdp=fsdp, devices=jax.devices())
        self.abstract = init_train_state(cfg, abstract=True)
        self.shardings = sh.param_shardings(self.abstract, self.mesh, min_size_mb=cfg.fsdp_min_size_mb)
        self.batch = sh.batch_sharding(self.mesh)
        self.cfg, self.sh = cfg, sh

    def put_state(self, state):
        return host_to_global(state, {k: self.shardings[k] for k in state})

    def put_replicated(self, tree):

        return host_to_global(tree, jax.tree.map(lambda _: self.sh.replicated(self.mesh), tree))

    def put_batch(self, tree):
        """This process's rows of the global batch (`Loader` gives each process its share)."""
        return rows_to_global(tree, self.batch)

    def init_state(self):
        """The fresh train state, created sharded: the params by a jitted init with out_shardings (or read
        from the openpi checkpoint on the host and placed shard by shard), the optimizer state likewise."""

        cfg = self.cfg
        # numpy keys: the same value in every process, accepted by a jit over a multi-process mesh
        init_key, train_key = (np.asarray(k) for k in jax.random.split(jax.random.PRNGKey(cfg.seed)))
        p_sh = self.shardings["params"]
        loader = _weight_loader(cfg)
        if not isinstance(loader, FreshInit):  # read on the host, placed shard by shard
            params = host_to_global(loader.load(cfg.policy, init_key), p_sh)
            print(f"mint: initial weights: {loader.describe()}")
        else:
            params = jax.jit(lambda k: init_policy_params(cfg.policy, k, load_pretrained=False), out_shardings=p_sh)(
                init_key
            )
        tx = _optimizer(cfg.optim, struct_of(params), cfg.policy.freeze)
        state = {
            "step": host_to_global(np.zeros((), np.int32), self.shardings["step"]),
            "params": params,
            "opt_state": jax.jit(tx.init, out_shardings=self.shardings["opt_state"])(params),
            "rng": host_to_global(train_key, self.shardings["rng"]),
        }
        if "ema_params" in self.abstract:
            state["ema_params"] = jax.jit(
                lambda p: jax.tree.map(jnp.array, p), out_shardings=self.shardings["ema_params"]
            )(params)
        return state

    def train_step(self, scfg, params_struct: Struct):
        """(state, tok_params, obs, actions, total_steps) -> (state, metrics), sharded, state donated;
        `total_steps` is fixed to the config's (it sets the schedule)."""
        cfg, sh = self.cfg, self.sh
        raw = train_step_fn(cfg.policy, scfg, cfg.optim, params_struct, cfg.augment)
        total = np.int32(cfg.steps)
        fn = sh.jit_train_step(
            lambda st, b: raw(st, b["tok"], b["obs"], b["actions"], total),
            self.shardings,
            {"tok": sh.replicated(self.mesh), "obs": self.batch, "actions": self.batch},
            self.mesh,
        )
        return lambda state, tok, obs, actions, _total: fn(state, {"tok": tok, "obs": obs, "actions": actions})


# ------------------------------------------------------------------------------ fine-tuning
def init_checkpoint_tokenizer(cfg: PolicyTrainConfig):
    """(tokenizer params, SDATConfig, assets, where) of the `--init-from` policy checkpoint: the tokenizer a
    fine-tuning run keeps frozen when none is given (its codes are the ones the policy learnt)."""
    init = MintCheckpoint.parse(cfg.init_from)
    _, tok_params, _, scfg, assets = load_policy(init.path, init.step, params=False)
    where = f"the tokenizer of --init-from {cfg.init_from}"
    check_tokenizer(cfg.policy, scfg, cfg.data.horizon, where=where)
    return tok_params, scfg, {**assets, "_where": f"--init-from {cfg.init_from}"}, where


# ------------------------------------------------------------------------------ the run
class _Run(lifecycle.Trainer):
    """The policy's parts of the shared life cycle (`train/lifecycle.py`): a frozen tokenizer, replicated
    or FSDP placement, a held batch evaluated every `eval_every` steps and at the end."""

    kind, section, items, unit = "policy", "policy", ITEMS, "frames"

    def __init__(self, cfg: PolicyTrainConfig, tok_path, tok_params, scfg, upstream: dict, progress: bool):
        self.cfg, self.tok_path, self.scfg, self.upstream, self.progress = cfg, tok_path, scfg, upstream, progress
        self.fsdp = FsdpPlacement(cfg) if cfg.fsdp != 1 else None
        if self.fsdp:
            self.put_state, self.put_batch = self.fsdp.put_state, self.fsdp.put_batch
            tok_params = self.fsdp.put_replicated(tok_params)
        else:
            self.put_state, self.put_batch = mesh_put("policy training")
        self.tok_params = tok_params

    def section_config(self):
        return self.cfg.policy.to_dict()

    def norm_stats(self, resumed):
        """The run's own statistics (`train/norm_stats.py`): saved with every checkpoint, read by inference."""
        self.stats, why = run_norm_stats(self.cfg.data, resumed, upstream=self.upstream, progress=self.progress)
        self.stats_asset = norm_stats_asset(self.cfg.data, self.stats)
        if self.stats is not None:
            if self.stats.actions.dim != self.scfg.action_dim:
                paths = ", ".join(s.path for s in self.cfg.data.datasets)
                raise ConfigError(
                    f"the data's actions have {self.stats.actions.dim} dims ({paths}); "
                    f"tokenizer {self.tok_path} encodes {self.scfg.action_dim}"
                )
            print(f"mint: normalisation statistics: {why}")
        return self.stats

    def abstract_state(self):
        return init_train_state(self.cfg, abstract=True)

    def init_state(self):
        return self.fsdp.init_state() if self.fsdp else self.put_state(init_train_state(self.cfg))

    def prepare(self, state):
        cfg, struct = self.cfg, struct_of(state["params"])
        self.n_train = num_params(state["params"], freeze=cfg.policy.freeze)
        print(
            f"mint: policy {cfg.name}: {self.n_train:,} trainable parameters "
            f"({num_params(state['params'], False):,} total)"
        )
        self.held = None
        if cfg.eval_batch:
            hb = held_batch(cfg, self.stats, cfg.eval_batch)
            self.held = (observation_from_batch(cfg.policy, hb), hb["actions"])
        self.eval_fn = make_eval_fn(cfg.policy, self.scfg)
        if self.fsdp:
            step_fn = self.fsdp.train_step(self.scfg, struct)
            print(f"mint: FSDP mesh {dict(self.fsdp.mesh.shape)}")
        else:
            step_fn = make_train_step(cfg.policy, self.scfg, cfg.optim, struct, cfg.augment, donate=donate_state())
        total = np.int32(cfg.steps)

        def one_step(state, batch):
            obs = self.put_batch(observation_from_batch(cfg.policy, batch))
            actions = self.put_batch(batch["actions"])
            return *step_fn(state, self.tok_params, obs, actions, total), len(batch["actions"])

        return one_step

    def data_config(self):
        return self.cfg.data

    def assets(self, step):
        cfg = self.cfg
        return {
            "policy_config": cfg.policy.to_dict(),
            "sdat_config": self.scfg.to_dict(),
            "norm_stats": self.stats_asset,
            "source": {
                "kind": "mint train policy",
                "preset": cfg.name,
                "step": step,
                "params": "EMA",
                "tokenizer": str(self.tok_path),
                "config": cfg.to_dict(),
            },
        }

    def extra_items(self):
        return {"tokenizer": self.tok_params}

    def logger_options(self):
        peak = fl.device_peak(jax.devices()[0].device_kind)
        return {
            "flops_per_item": fl.policy_train_flops_per_frame(self.cfg.policy),
            "peak_flops": peak * jax.device_count() if peak else None,
        }

    def evaluate(self, state):
        """The EMA params (the params without EMA), greedy, on the held batch: (metrics, predicted actions)."""
        m, pred = self.eval_fn(state.get("ema_params", state["params"]), self.tok_params, *self.held)
        return {k: float(v) for k, v in jax.device_get(m).items()}, np.asarray(pred)

    def after_step(self, state, step, log, workdir):
        cfg = self.cfg
        if self.held is not None and cfg.eval_every and step % cfg.eval_every == 0 and step != cfg.steps:
            m, _ = self.evaluate(state)
            log.write(f"eval @ {step}: " + " ".join(f"{k[5:]} {v:.4f}" for k, v in m.items()))
            if is_primary():
                with open(workdir / "eval_metrics.jsonl", "a") as f:
                    f.write(json.dumps({"step": step, **m}) + "\n")

    def finished(self, workdir):
        return not self.cfg.eval_batch or (workdir / "eval" / "metrics.json").exists()

    def finish(self, state, step, workdir, preempted):
        out = {"trainable_params": self.n_train}
        if self.held is None or preempted:
            return out
        m, pred = self.evaluate(state)  # every process: one program
        out["eval"] = m
        if is_primary():
            d, actions = workdir / "eval", self.held[1]
            d.mkdir(exist_ok=True)
            atomic_write_text(
                d / "metrics.json", json.dumps({"step": step, "num_frames": int(len(actions)), **m}, indent=2)
            )
            plot_actions(d / "actions.png", np.asarray(actions), pred)
            scores = " ".join(f"{k[5:]} {v:.4f}" for k, v in m.items())
            print(f"mint: eval (EMA params, greedy) on {len(actions)} held frames: {scores} -> {d}")
        return out


def train(
    cfg: PolicyTrainConfig,
    workdir,
    *,
    tokenizer=None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    wandb: str | None = None,
) -> dict:
    """Train (or continue) `cfg` in `workdir`; returns a summary dict. The frozen tokenizer: `tokenizer`, else the
    config's, else (fine-tuning, `cfg.init_from`) the one the init checkpoint was trained with."""
    given = tok_path = tokenizer or cfg.tokenizer
    if tok_path:
        tok_params, scfg, tok_assets = load_frozen_tokenizer(tok_path, cfg.policy, cfg.data.horizon)
        upstream = {**tok_assets, "_where": f"tokenizer {tok_path}"}
    elif cfg.init_from:
        tok_params, scfg, upstream, tok_path = init_checkpoint_tokenizer(cfg)
    else:
        load_frozen_tokenizer(None, cfg.policy, cfg.data.horizon)  # raises: names the flag
    stats_asset = upstream.get("norm_stats")
    if stats_from_asset(stats_asset) is None and cfg.data.normalization != "none":
        raise ConfigError(
            f"tokenizer {tok_path} was trained without normalisation statistics but the data "
            f"config normalises ({cfg.data.normalization}); train both the same way"
        )
    data = cfg.data
    if stats_asset:  # the tokenizer's codes were learnt on data normalised this way
        data = data.replace(
            normalization=stats_asset["normalization"],
            clip_normalized=stats_asset.get("clip_normalized", data.clip_normalized),
        )
    cfg = cfg.replace(data=data, tokenizer=str(given) if given else None)
    return lifecycle.run(
        _Run(cfg, tok_path, tok_params, scfg, upstream, progress),
        workdir,
        resume=resume,
        overwrite=overwrite,
        progress=progress,
        wandb=wandb,
    )
