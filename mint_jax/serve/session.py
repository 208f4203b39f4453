"""One connection's control loop: its own ensembler, pending actions, step count and pending injection,
on the server's shared model (`Policy.session`).

    session = Session(policy.session(seed), adapter, mode="chunk")
    reply = session.handle(msg)        # msg: a decoded request; raises `MintError` on bad input

A request is an observation in the adapter's layout plus, optionally, these controls (`CONTROLS`):

    reset           true: start a new episode first (forget the ensembler's chunks and pending actions);
                    a request of controls only, e.g. {"reset": true}, answers {"reset": true, "mint": {...}}
    mode            "chunk" | "step" (default: the server's): may change only at an episode's start
    inject_actions  float (H, A): a demonstration chunk in the layout's action convention; its SDAT tokens'
                    first `inject_scales` scales (default 1: the intent token s1) are forced
    inject_tokens   int (n_1,): the s1 tokens themselves; or a list of arrays, one per leading scale
    inject_scales   int, with inject_actions

An injection applies to the next chunk the session plans (in chunk mode: this request's).

Modes, K = the policy's `n_action_steps` (`mint serve --replan-every K`), H its horizon:

    chunk   every request plans a chunk: "actions" (H, A), the intent ensembler's blend of the chunks that
            cover the next H steps; the client executes the first K (openpi's LIBERO client:
            `actions[:replan_steps]`, with replan_steps = K) and the session advances K steps
    step    every request returns one action, "actions" (A,); a chunk is planned every K requests
            (`Policy.infer`)

Replies also carry "policy_timing" {"infer_ms"} and "mint" {"step", "new_chunk", "injected", "mode"}
(plain numbers and strings, so openpi's `ActionChunkBroker` slices only "actions"). A request that fails
changes nothing in the session. A is the checkpoint's action size (`SDATConfig.action_dim`: 7, MetaWorld 4).
"""

from __future__ import annotations

import time

import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.policy.api import Policy
from mint_jax.policy.observation import ObservationError
from mint_jax.serve.adapters import Adapter

MODES = ("chunk", "step")
CONTROLS = ("reset", "mode", "inject_actions", "inject_tokens", "inject_scales")


def _flag(key: str, value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ObservationError(f"'{key}' must be true or false, got {type(value).__name__}")


def _int_array(key: str, value) -> np.ndarray:
    if isinstance(value, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        value = np.asarray(value, np.int64)
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "iu":
        got = f"an array of dtype {value.dtype}" if isinstance(value, np.ndarray) else type(value).__name__
        raise ObservationError(f"'{key}' must be an int array, got {got}")
    return value


class Session:
    """The state of one client's episode; `handle` runs on the server's model thread."""

    def __init__(self, policy: Policy, adapter: Adapter, *, mode: str = "chunk"):
        if mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {mode!r}")
        self.policy, self.adapter, self.default_mode = policy, adapter, mode
        self.reset()

    def reset(self) -> None:
        """A new episode: empty ensembler, no pending actions or injection, step 0."""
        self.policy.reset()
        self.mode, self.step, self.fresh, self.pending = self.default_mode, 0, True, None

    # ------------------------------------------------------------------ controls
    def _mode(self, value, reset: bool) -> str:
        if value is None:
            return self.default_mode if reset else self.mode
        if value not in MODES:
            raise ObservationError(f"'mode' must be one of {list(MODES)}, got {value!r:.40}")
        if value != self.mode and not (reset or self.fresh):
            raise ObservationError(f"'mode' changes from {self.mode} to {value} mid-episode (send it with reset: true)")
        return value

    def _tokens(self, value) -> list[np.ndarray]:
        """inject_tokens -> [(1, n_k) int32 for the leading scales], checked against the policy."""
        cfg = self.policy.cfg
        per_scale = value if isinstance(value, list) and value and not isinstance(value[0], int) else [value]
        if len(per_scale) > cfg.num_scales:
            raise ObservationError(f"'inject_tokens' has {len(per_scale)} scales, the policy {cfg.num_scales}")
        out = []
        for k, t in enumerate(per_scale):
            key = f"inject_tokens[{k}]" if len(per_scale) > 1 else "inject_tokens"
            t = _int_array(key, t)
            n = cfg.scales[k]
            if t.shape not in ((n,), (1, n)):
                raise ObservationError(f"'{key}' has shape {t.shape}, expected ({n},) (scale {k + 1}'s tokens)")
            if t.min() < 0 or t.max() >= cfg.codebook_size:
                raise ObservationError(f"'{key}' has tokens outside 0..{cfg.codebook_size - 1}")
            out.append(t.reshape(1, n).astype(np.int32))
        return out

    def _demo(self, value, scales) -> list[np.ndarray]:
        """inject_actions (H, A) in the layout's units -> the forced tokens of its first `scales` scales."""
        h, a, k_max = self.policy.sdat_cfg.horizon, self.policy.sdat_cfg.action_dim, self.policy.cfg.num_scales
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf":
            raise ObservationError(f"'inject_actions' must be a float array ({h}, {a}), got {type(value).__name__}")
        if value.shape not in ((h, a), (1, h, a)):
            raise ObservationError(f"'inject_actions' has shape {value.shape}, expected ({h}, {a}) (one chunk)")
        if not np.isfinite(value).all():
            raise ObservationError("'inject_actions' has NaN/inf")
        scales = 1 if scales is None else scales
        if isinstance(scales, bool) or not isinstance(scales, (int, np.integer)) or not 1 <= scales <= k_max:
            raise ObservationError(f"'inject_scales' must be an int in 1..{k_max}, got {scales!r:.40}")
        tokens = self.policy.demo_tokens(self.adapter.actions_in(value.reshape(h, a)))
        return [t.astype(np.int32) for t in tokens[: int(scales)]]

    def _injection(self, c: dict) -> list[np.ndarray] | None:
        if "inject_actions" in c and "inject_tokens" in c:
            raise ObservationError("send 'inject_actions' or 'inject_tokens', not both")
        if "inject_scales" in c and "inject_actions" not in c:
            raise ObservationError("'inject_scales' needs 'inject_actions'")
        if "inject_tokens" in c:
            return self._tokens(c["inject_tokens"])
        if "inject_actions" in c:
            return self._demo(c["inject_actions"], c.get("inject_scales"))
        return None

    # ------------------------------------------------------------------ requests
    def handle(self, msg: dict) -> dict:
        """One request -> its reply (see the module docstring). Everything is checked before anything changes."""
        obs = dict(msg)
        c = {k: obs.pop(k) for k in CONTROLS if k in obs}
        reset = _flag("reset", c["reset"]) if "reset" in c else False
        mode = self._mode(c.get("mode"), reset)
        forced = self._injection(c)
        raw = self.adapter.observation(obs) if obs or not c else None
        if reset:
            self.reset()
        self.mode = mode
        if forced is not None:
            self.pending = forced
        if raw is None:
            return {"reset": reset, "mint": self._info(False, False)}
        self.fresh = False
        t0 = time.perf_counter()
        actions, new_chunk, injected = self._chunk(raw) if mode == "chunk" else self._step(raw)
        infer_ms = 1e3 * (time.perf_counter() - t0)
        reply = {"actions": self.adapter.actions_out(actions), "policy_timing": {"infer_ms": infer_ms}}
        reply["mint"] = self._info(new_chunk, injected)
        return reply

    def _chunk(self, raw: dict):
        forced, self.pending = self.pending, None
        acts = self.policy.infer_chunk(raw, forced=forced, n_return=self.policy.sdat_cfg.horizon)
        self.step += self.policy.n_action_steps
        return acts, True, forced is not None

    def _step(self, raw: dict):
        new_chunk = self.policy.pending_actions == 0
        forced = self.pending if new_chunk else None
        action = self.policy.infer(raw, forced=forced)
        if new_chunk:
            self.pending = None
        self.step += 1
        return action, new_chunk, forced is not None

    def _info(self, new_chunk: bool, injected: bool) -> dict:
        return {"step": self.step, "new_chunk": new_chunk, "injected": injected, "mode": self.mode}


def warm_up(policy: Policy, adapter: Adapter) -> float:
    """Compile what requests run (a chunk with and without a forced intent token, both reply lengths, the demo
    encoder) on a throwaway session, before the first client; returns the seconds it took."""
    t0 = time.perf_counter()
    spec, p = adapter.spec, policy.session(seed=0)
    h, w = spec.image_size
    raw = {"images": {c: np.zeros((h, w, 3), np.uint8) for c in spec.cameras}} if spec.cameras else {}
    if spec.state_dim:
        raw["state"] = np.zeros(spec.state_dim, np.float32)
    if spec.takes_prompt:
        raw["prompt"] = "warm up"
    p.infer_chunk(raw, n_return=p.sdat_cfg.horizon)
    tokens = p.demo_tokens(np.zeros((p.sdat_cfg.horizon, p.sdat_cfg.action_dim), np.float32))
    p.infer_chunk(raw, forced=tokens[:1])
    return time.perf_counter() - t0
