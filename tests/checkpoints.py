"""Stand-in tokenizer and policy checkpoints for the load-error and CLI tests.

They are written by the writers training uses (`save_tokenizer`; `save_train_state` into a manager of the
policy trainer's items under WORKDIR/checkpoints) with real configs and statistics but a two-number
parameter tree: the paths under test read the layout, the assets and the configs, never the weights, and
a real policy costs a compile per test module.
"""

import pathlib

import numpy as np

STAND_IN_PARAMS = {"stand_in": np.zeros(2, np.float32)}
DROP = object()  # an `assets` value: leave that entry out


def stats_asset(state_dim: int, normalization: str = "quantile", action_dim: int = 7) -> dict:
    """The `norm_stats` asset a trainer records (`train/norm_stats.py: norm_stats_asset`), for `state_dim`."""

    def stats(d):
        return {"mean": [0.0] * d, "std": [1.0] * d, "q01": [-1.0] * d, "q99": [1.0] * d}

    return {
        "normalization": normalization,
        "clip_normalized": True,
        "norm_stats": {"actions": stats(action_dim), "state": stats(state_dim)},
        "metadata": {},
    }


def tokenizer_checkpoint(directory, sdat_cfg, *, state_dim: int = 8, step: int = 0) -> pathlib.Path:
    from mint_jax.tokenizer.checkpoint import save_tokenizer

    return save_tokenizer(
        directory,
        STAND_IN_PARAMS,
        sdat_cfg,
        step=step,
        norm_stats=stats_asset(state_dim),
        source={"kind": "test stand-in"},
    )


def policy_checkpoint(
    workdir, policy_cfg, sdat_cfg, *, state_dim: int, step: int = 1, assets: dict | None = None
) -> pathlib.Path:
    """A `mint train policy` workdir with one checkpoint `step`; `assets` replaces asset entries (DROP:
    removes one)."""
    from mint_jax.files import checkpoint_manager as manager
    from mint_jax.train.common import save_train_state
    from mint_jax.train.policy import ITEMS

    wd = pathlib.Path(workdir)
    state = {"step": np.int32(step), "params": STAND_IN_PARAMS, "opt_state": {}, "rng": np.zeros(2, np.uint32)}
    a = {
        "policy_config": policy_cfg.to_dict(),
        "sdat_config": sdat_cfg.to_dict(),
        "norm_stats": stats_asset(state_dim),
        "source": {"kind": "mint train policy", "tokenizer": "/runs/sdat", "step": step},
    }
    a.update(assets or {})
    a = {k: v for k, v in a.items() if v is not DROP}
    mgr = manager(wd / "checkpoints", item_names=ITEMS)
    try:
        save_train_state(mgr, state, a, extra={"tokenizer": STAND_IN_PARAMS}, wait=True)
    finally:
        mgr.close()
    return wd


def random_policy_checkpoint(
    workdir,
    policy_preset: str = "mint30m_dummy",
    tokenizer_preset: str = "sdat_dummy",
    *,
    state_dim: int = 8,
    norm_stats: dict | None = None,
) -> pathlib.Path:
    """A servable `mint train policy` workdir (step 5): the presets' configs with random weights of the right
    shapes (no training, no compile); `norm_stats` (a `norm_stats` asset, e.g. computed on a dataset) or the
    unit statistics of `state_dim` and the tokenizer's action dims."""
    import jax

    from mint_jax.configs.policy import get_preset as policy_cfg
    from mint_jax.configs.tokenizer import get_preset as tokenizer_cfg
    from mint_jax.files import checkpoint_manager as manager
    from mint_jax.policy.weights import init_policy_params, random_params
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train.common import save_train_state
    from mint_jax.train.policy import ITEMS

    pcfg, scfg = policy_cfg(policy_preset).policy, tokenizer_cfg(tokenizer_preset).sdat
    key = jax.random.PRNGKey(0)
    params = random_params(jax.eval_shape(lambda k: init_policy_params(pcfg, k, load_pretrained=False), key), 1)
    chunk = np.zeros((1, scfg.horizon, scfg.action_dim), np.float32)
    tok = random_params(jax.eval_shape(SDAT(scfg).init, key, chunk)["params"], 2)
    state = {"step": np.int32(5), "params": params, "opt_state": {}, "rng": np.zeros(2, np.uint32)}
    assets = {
        "policy_config": pcfg.to_dict(),
        "sdat_config": scfg.to_dict(),
        "norm_stats": norm_stats or stats_asset(state_dim, action_dim=scfg.action_dim),
        "source": {"kind": "mint train policy", "preset": policy_preset, "step": 5},
    }
    wd = pathlib.Path(workdir)
    mgr = manager(wd / "checkpoints", item_names=ITEMS)
    try:
        save_train_state(mgr, state, assets, extra={"tokenizer": tok}, wait=True)
    finally:
        mgr.close()
    return wd
