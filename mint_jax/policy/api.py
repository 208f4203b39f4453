"""Inference in three lines:

    from mint_jax.policy.api import Policy
    policy = Policy.load("runs/mint30m")                      # a `mint train policy` workdir / checkpoint
    actions = policy.infer({"images": {"primary": img, "wrist": img2}, "state": s, "prompt": "open the drawer"})

`infer` takes one observation in *dataset units* (raw state, uint8 images; leading batch axis optional)
and returns the next `n_action_steps` actions (n, 7) in dataset units (the canonical layout: motion
deltas + gripper in [0, 1], 1 = open). Every `n_action_steps` calls of the environment it runs the
jitted generator (prefill + one forward per scale + SDAT decode), adds the chunk to the ensembler
(intent-based by default: `EnsembleConfig`), and returns the blended actions.

Lower-level: `Policy.sample(obs, forced=...)` returns the whole generator output (tokens per scale,
normalised chunk, confidence, intent) for a batch; `Policy.demo_tokens(actions)` tokenises demonstration
chunks for intent injection (`forced=[idx_1]`).

Several control loops on one model (a policy server's connections): `policy.session(seed)` is a copy with its
own ensembler, pending actions and sampling key that shares the parameters and the compiled functions.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mint_jax.data.normalize import Normalizer
from mint_jax.errors import DataError, MintError
from mint_jax.files import checkpoint_manager
from mint_jax.models import layer_stack
from mint_jax.policy import ensemble as ens
from mint_jax.policy.config import PolicyConfig
from mint_jax.policy.decode import SamplingConfig, generate, generate_fn
from mint_jax.policy.frozen_tokenizer import check_tokenizer
from mint_jax.policy.model import build_policy
from mint_jax.policy.observation import ObservationError, make_observation
from mint_jax.tokenizer.checkpoint import resolve_checkpoint_dir
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.model import SDAT

ITEMS = ("params", "tokenizer", "assets")
# PolicyConfig.layer_unroll that removes every layer loop (the modules clamp it to their depth)
NO_LAYER_LOOP = 1024


def inference_config(cfg: PolicyConfig, layer_unroll: int | None = None) -> PolicyConfig:
    """The config a `Policy` runs: `layer_unroll` as given, else no layer loops on an accelerator (a GPU pays a
    host round trip per loop iteration: MINT-4B batch-1 latency 25.96 -> 20.10 ms on an H100, 2026-12-22,
    for a 54 s instead of 11 s compile) and the trained config's loops on the CPU (shorter compile)."""
    if layer_unroll is None:
        layer_unroll = cfg.layer_unroll if jax.default_backend() == "cpu" else NO_LAYER_LOOP
    return cfg.replace(layer_unroll=layer_unroll)


class PolicyCheckpointError(MintError):
    pass


def load_policy(path, step: int | None = None, *, params: bool = True):
    """(policy params, tokenizer params, PolicyConfig, SDATConfig, assets) from a checkpoint dir or a
    training workdir (latest step by default). `params=False`: the policy params are not read (None), e.g. to
    take only a checkpoint's tokenizer and statistics."""

    d = resolve_checkpoint_dir(path)
    mgr = checkpoint_manager(d, create=False, item_names=ITEMS + ("train_state",))
    try:
        steps = mgr.all_steps()
        if not steps:
            raise PolicyCheckpointError(f"{d}: no checkpoint steps found")
        step = mgr.latest_step() if step is None else step
        if step not in steps:
            raise PolicyCheckpointError(f"{d}: no step {step} (available: {sorted(steps)})")
        try:
            r = mgr.restore(
                step,
                args=ocp.args.Composite(
                    **({"params": ocp.args.StandardRestore()} if params else {}),
                    tokenizer=ocp.args.StandardRestore(),
                    assets=ocp.args.JsonRestore(),
                ),
            )
        except Exception as e:  # orbax raises many types for damaged or foreign directories
            raise PolicyCheckpointError(
                f"{d}/{step}: cannot restore params/tokenizer/assets "
                f"({type(e).__name__}: {e}); is this a policy checkpoint?"
            ) from None
    finally:
        mgr.close()
    assets = dict(r["assets"])
    for key in ("policy_config", "sdat_config"):
        if key not in assets:
            raise PolicyCheckpointError(f"{d}/{step}/assets: no '{key}' (not a policy checkpoint?)")
    try:  # e.g. a field this version does not know (a checkpoint of another mint_jax version)
        pcfg, scfg = PolicyConfig.from_dict(assets["policy_config"]), SDATConfig.from_dict(assets["sdat_config"])
    except (MintError, TypeError, ValueError, KeyError) as e:
        raise PolicyCheckpointError(
            f"{d}/{step}/assets: unreadable policy/SDAT config ({type(e).__name__}: {e})"
        ) from None
    return (r["params"] if params else None), r["tokenizer"], pcfg, scfg, assets


class Policy:
    def __init__(
        self,
        params,
        tokenizer_params,
        cfg: PolicyConfig,
        sdat_cfg: SDATConfig,
        *,
        norm_stats: dict | None = None,
        sampling: SamplingConfig = SamplingConfig(),
        ensemble: ens.EnsembleConfig | None = ens.EnsembleConfig(),
        n_action_steps: int = 4,
        seed: int = 0,
        layer_unroll: int | None = None,
    ):
        """`layer_unroll`: see `inference_config` (None: no layer loops on accelerators)."""
        check_tokenizer(cfg, sdat_cfg)
        cfg = inference_config(cfg, layer_unroll)
        if not 1 <= n_action_steps <= sdat_cfg.horizon:
            raise MintError(f"n_action_steps {n_action_steps} must be in 1..{sdat_cfg.horizon} (the horizon)")
        self.cfg, self.sdat_cfg = cfg, sdat_cfg
        # without layer loops, per-layer weight buffers: no weight copy per matmul, half the compile time
        # (models/layer_stack.py)
        params = layer_stack.split_if_unrolled(params, cfg.layer_unroll)
        self.params = {"policy": params, "tokenizer": tokenizer_params}
        self.model, self.sdat = build_policy(cfg), SDAT(sdat_cfg)
        self.sampling, self.n_action_steps = sampling, n_action_steps
        self.normalizer = Normalizer.from_asset(norm_stats)
        self._gen = generate_fn(self.model, self.sdat, sampling)
        self._rng = jax.random.PRNGKey(seed)
        self.ensemble_cfg = ensemble
        self._ens = None
        self._queue: list[np.ndarray] = []
        # compiled lazily, shared with every `session()` copy: the SDAT encoder, an ensembler to copy
        self._compiled: dict = {}

    @staticmethod
    def load(path, step: int | None = None, **kw) -> Policy:
        params, tok, cfg, scfg, assets = load_policy(path, step)
        return Policy(params, tok, cfg, scfg, norm_stats=assets.get("norm_stats"), **kw)

    def session(self, seed: int = 0) -> Policy:
        """Another control loop on this model: a copy with its own ensembler, pending actions and sampling
        key (`seed`) that shares the parameters and the compiled functions (no compile, no copy of weights)."""
        s = copy.copy(self)
        s._rng = jax.random.PRNGKey(seed)
        s.reset()
        return s

    def with_control(self, *, n_action_steps: int, ensemble: ens.EnsembleConfig | None) -> Policy:
        """A copy that executes `n_action_steps` per chunk and blends chunks with `ensemble`; it shares the
        parameters and the compiled model (its ensembler is built anew when these settings differ)."""
        if not 1 <= n_action_steps <= self.sdat_cfg.horizon:
            raise MintError(f"n_action_steps {n_action_steps} must be in 1..{self.sdat_cfg.horizon} (the horizon)")
        s = copy.copy(self)
        if (n_action_steps, ensemble) != (self.n_action_steps, self.ensemble_cfg):
            s._compiled = {k: v for k, v in self._compiled.items() if k != "ensembler"}
        s.n_action_steps, s.ensemble_cfg = n_action_steps, ensemble
        s.reset()
        return s

    # ------------------------------------------------------------------ units (`self.normalizer`)
    def normalize_state(self, state):
        """Raw state (..., S) -> model units (numpy); a wrong size is an `ObservationError`."""
        try:
            return self.normalizer.normalize_state(state)
        except DataError as e:
            raise ObservationError(str(e)) from None

    def unnormalize_actions(self, actions):
        return self.normalizer.unnormalize_actions(actions)

    def normalize_actions(self, actions):
        return self.normalizer.normalize_actions(actions)

    # ------------------------------------------------------------------ batched core
    def observation(self, raw: dict) -> dict:
        """A raw observation dict (images, image_masks, state in dataset units, prompt) -> model input."""
        unknown = sorted(set(raw) - {"images", "image_masks", "state", "prompt"})
        if unknown:
            raise ObservationError(
                f"observation has unknown keys {unknown} (expected images, image_masks, state, prompt)"
            )
        state = raw.get("state")
        if state is not None:
            state = self.normalize_state(np.atleast_2d(np.asarray(state, np.float32)))
        return make_observation(
            self.cfg,
            images=raw.get("images"),
            image_masks=raw.get("image_masks"),
            state=state,
            prompt=raw.get("prompt"),
        )

    def generate(self, params, obs: dict, rng, *, sampling: SamplingConfig | None = None, forced=None) -> dict:
        """The generator's output (`policy/decode.py: generate`) for a model-input batch: pure and
        traceable, for callers that jit their own loop around it (the MJX evaluator). `sampling`
        defaults to the policy's."""
        return generate(self.model, self.sdat, params, obs, rng, sampling=sampling or self.sampling, forced=forced)

    def sample(self, obs: dict, *, forced=None, rng=None) -> dict:
        """Generator output for a model-input batch (see `policy/decode.py`), as numpy; `actions`
        and `raw` are normalised, `actions_raw_units` in dataset units."""
        if rng is None:
            self._rng, rng = jax.random.split(self._rng)
        if forced is not None:
            forced = [jnp.asarray(f, jnp.int32) for f in forced]
        out = jax.device_get(self._gen(self.params, jax.tree.map(jnp.asarray, obs), rng, forced))
        out["actions_raw_units"] = self.unnormalize_actions(out["actions"])
        return out

    def demo_tokens(self, actions_raw):
        """Demonstration chunks (B, H, 7) in dataset units -> SDAT tokens [K x (B, n_k)] (intent
        injection: pass `forced=[tokens[0]]`; `policy/injection.py` picks chunks per step)."""
        return self.demo_tokens_normalized(self.normalize_actions(actions_raw))

    def demo_tokens_normalized(self, chunks):
        a = np.asarray(chunks, np.float32)
        if a.ndim == 2:
            a = a[None]
        h, d = self.sdat_cfg.horizon, self.sdat_cfg.action_dim
        if a.ndim != 3 or a.shape[1:] != (h, d):
            raise ObservationError(f"demo chunks have shape {a.shape}, expected (B, {h}, {d})")
        fn = self._compiled.get("encode")
        if fn is None:
            sdat = self.sdat
            fn = self._compiled["encode"] = jax.jit(lambda p, x: sdat.apply({"params": p}, x, method=SDAT.encode))
        return [np.asarray(i) for i in jax.device_get(fn(self.params["tokenizer"], a))]

    # ------------------------------------------------------------------ stateful control loop
    def reset(self):
        """Forget the ensembler's chunks and the pending actions (new episode)."""
        self._ens = None
        self._queue = []

    @property
    def pending_actions(self) -> int:
        """Actions of the last chunk `infer` has still to hand out (0: its next call generates a chunk)."""
        return len(self._queue)

    def infer(self, raw: dict, *, forced=None) -> np.ndarray:
        """One control step: the next action (7,) in dataset units. A new chunk is generated every
        `n_action_steps` calls (and blended by the ensembler); `forced` injects scale tokens."""
        if not self._queue:
            chunk = self.infer_chunk(raw, forced=forced)
            self._queue = list(chunk)
        return self._queue.pop(0)

    def infer_chunk(self, raw: dict, *, forced=None, n_return: int | None = None) -> np.ndarray:
        """Generate a chunk now and return the next `n_action_steps` blended actions (n, 7), dataset units.
        `n_return` (at most the horizon) returns that many instead, for a caller that executes the first
        `n_action_steps` and plans again (openpi's clients); the ensembler's step still advances by
        `n_action_steps`."""
        n = self.n_action_steps if n_return is None else n_return
        if not 1 <= n <= self.sdat_cfg.horizon:
            raise MintError(f"n_return {n} must be in 1..{self.sdat_cfg.horizon} (the horizon)")
        obs = self.observation(raw)
        b = len(next(iter(jax.tree.leaves(obs))))
        if b != 1:
            raise ObservationError(f"infer takes one observation (batch 1), got batch {b}; use sample() for batches")
        out = self.sample(obs, forced=forced)
        chunk = out["actions"][0]
        if self.ensemble_cfg is None:
            acts = chunk[:n]
        else:
            if self._ens is None:
                self._ens = self._new_ensembler(chunk.shape[-1], out["intent"].shape[-1])
            self._ens.add(jnp.asarray(chunk), jnp.asarray(out["intent"][0]), float(out["confidence"][0]))
            acts = np.asarray(self._ens.act(n))
            self._ens.now -= n - self.n_action_steps
        return self.unnormalize_actions(acts)

    def _new_ensembler(self, action_dim: int, intent_dim: int) -> ens.Ensembler:
        """An empty ensembler; all of this policy's (and its sessions') share one's compiled functions."""
        proto = self._compiled.get("ensembler")
        if proto is None:
            cap = -(-self.sdat_cfg.horizon // self.n_action_steps) + 1
            # re-binarise the dims the tokenizer decodes as grippers (none for MetaWorld's continuous grab effort)
            cfg = dataclasses.replace(self.ensemble_cfg, gripper_dims=tuple(self.sdat_cfg.layout.grippers))
            proto = self._compiled["ensembler"] = ens.Ensembler(
                cfg,
                capacity=cap,
                horizon=self.sdat_cfg.horizon,
                action_dim=action_dim,
                intent_dim=intent_dim,
            )
        e = copy.copy(proto)
        e.reset()
        return e
