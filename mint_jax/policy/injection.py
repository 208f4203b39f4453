"""One-shot intent injection: fix the coarsest scale(s) from a single demonstration.

    inj = IntentInjector.from_demo(policy, demo_actions, strategy="time")          # (T, 7) dataset units
    for t in range(steps):
        a = policy.infer(obs, forced=inj.forced(t, obs))   # s1 := the demo's intent token, rest generated

The demo episode is chunked from every step (H actions, 'hold' padding past its end: zero motion,
gripper held) and tokenised with the policy's frozen SDAT; `num_scales` (default 1: the intent token
s1) leading scales of the chosen chunk are forced. Which demo chunk is used at rollout step t
(`strategy`; the paper leaves it open, REFERENCE-policy §5.10):

    'time'       the chunk that starts at the demo's step t (clamped to its last step)
    'state'      the demo step whose normalised proprio state is nearest (L2) to the live one
    'embedding'  the demo step whose context embedding (mean of the valid context tokens of the
                 policy's own encoder: images + state [+ language]) is nearest (cosine); needs the
                 demo's observations
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError
from mint_jax.models import layer_stack

STRATEGIES = ("time", "state", "embedding")


def chunk_episode(actions_TA, horizon: int, zero_A, gripper_dims=(6,)) -> np.ndarray:
    """(T, A) -> (T, H, A) chunks from every step, 'hold' padded (motion dims = `zero_A`, the
    zero action in these units; gripper dims hold the last value) — the data layer's convention."""
    a = np.asarray(actions_TA, np.float32)
    t = len(a)
    idx = np.arange(t)[:, None] + np.arange(horizon)[None, :]
    chunks = a[np.minimum(idx, t - 1)]
    pad = idx >= t
    motion = ~np.isin(np.arange(a.shape[1]), gripper_dims)
    return np.where(pad[..., None] & motion, np.asarray(zero_A, np.float32), chunks)


@dataclasses.dataclass
class IntentInjector:
    tokens: list  # [num_scales x (T, n_k)] the demo's leading-scale tokens per start step
    strategy: str = "time"
    keys: np.ndarray | None = None  # (T, E) retrieval keys for 'state' / 'embedding'
    policy: object = None

    @staticmethod
    def from_demo(
        policy, demo_actions, *, strategy: str = "time", num_scales: int = 1, demo_states=None, demo_observations=None
    ) -> IntentInjector:
        """`policy`: a `mint_jax.policy.api.Policy`. Actions / states in dataset units, (T, 7) / (T, S);
        `demo_observations`: a list of T raw observation dicts (for 'embedding')."""
        if strategy not in STRATEGIES:
            raise ConfigError(f"injection strategy must be one of {STRATEGIES}, got {strategy!r}")
        k_max = policy.cfg.num_scales
        if not 1 <= num_scales <= k_max:
            raise ConfigError(f"num_scales {num_scales} must be in 1..{k_max}")
        a = np.asarray(demo_actions, np.float32)
        if a.ndim != 2 or a.shape[1] != policy.sdat_cfg.action_dim or len(a) == 0:
            raise ConfigError(f"demo actions have shape {a.shape}, expected (T, {policy.sdat_cfg.action_dim})")
        zero = policy.normalize_actions(np.zeros((1, a.shape[1]), np.float32))[0]
        chunks = chunk_episode(policy.normalize_actions(a), policy.sdat_cfg.horizon, zero)
        toks = policy.demo_tokens_normalized(chunks)[:num_scales]
        keys = None
        if strategy == "state":
            if demo_states is None:
                raise ConfigError("strategy 'state' needs demo_states (T, S)")
            s = np.asarray(demo_states, np.float32)
            if len(s) != len(a):
                raise ConfigError(f"demo_states has {len(s)} steps, demo_actions {len(a)}")
            keys = np.asarray(policy.normalize_state(s))
        elif strategy == "embedding":
            if demo_observations is None or len(demo_observations) != len(a):
                raise ConfigError("strategy 'embedding' needs demo_observations: one raw observation per demo step")
            keys = np.concatenate([context_embedding(policy, o) for o in demo_observations])
        return IntentInjector(toks, strategy, keys, policy)

    def index(self, step: int, raw_obs=None) -> int:
        t = len(self.tokens[0])
        if self.strategy == "time":
            return int(min(max(step, 0), t - 1))
        if raw_obs is None:
            raise ConfigError(f"strategy '{self.strategy}' needs the live observation")
        if self.strategy == "state":
            q = np.asarray(self.policy.normalize_state(np.atleast_2d(np.asarray(raw_obs["state"], np.float32))))
            return int(np.argmin(np.sum((self.keys - q) ** 2, axis=1)))
        q = context_embedding(self.policy, raw_obs)
        kn = self.keys / np.maximum(np.linalg.norm(self.keys, axis=1, keepdims=True), 1e-12)
        qn = q / max(float(np.linalg.norm(q)), 1e-12)
        return int(np.argmax(kn @ qn[0]))

    def forced(self, step: int, raw_obs=None) -> list:
        """`forced` for `Policy.infer` / `sample`: [(1, n_k)] for the injected scales."""
        i = self.index(step, raw_obs)
        return [tok[i : i + 1] for tok in self.tokens]


def context_embedding(policy, raw_obs) -> np.ndarray:
    """(1, D): the mean of the valid context tokens of one observation (policy's own encoder)."""
    fn = policy.__dict__.get("_ctx_embed")
    if fn is None:

        def embed(params, obs):
            ctx, valid, _ = policy.model.apply(
                {"params": layer_stack.restack(params)}, obs, method=type(policy.model).encode_context
            )
            m = valid.astype(jnp.float32)[..., None]
            return jnp.sum(ctx * m, 1) / jnp.maximum(jnp.sum(m, 1), 1.0)

        fn = policy.__dict__["_ctx_embed"] = jax.jit(embed)
    obs = policy.observation(raw_obs)
    return np.asarray(fn(policy.params["policy"], jax.tree.map(jnp.asarray, obs)))
