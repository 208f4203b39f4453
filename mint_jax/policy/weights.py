"""A policy's initial weights, behind one interface: fresh, from an openpi (π0.5 / π0) checkpoint, or from a
MINT policy checkpoint (openpi's `WeightLoader` pattern).

    loader = weight_loader(openpi="ckpts/pi05_base")          # or mint="runs/bridge@20000", or nothing: fresh
    params = loader.load(pcfg, jax.random.PRNGKey(0))

    FreshInit        one jitted init; MINT-30M's pretrained frozen encoders (BERT, DINOv2, SigLIP) then read
                     from their weight files
    OpenpiWeights    MINT-4B: SigLIP + the PaliGemma LLM (and with `expert` the action expert) bit for bit from
                     the checkpoint, the rest fresh, never materialising a random backbone
    MintCheckpoint   every leaf from a MINT policy checkpoint (a workdir or checkpoint dir, `@STEP` optional);
                     its tree must be the policy's (a missing leaf or another shape names the path)

`interop/openpi.py` only reads the foreign files; building policy parameters from them happens here.
`convert_openpi` writes a MINT-4B init checkpoint (`mint convert openpi`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import shutil
import tempfile
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from mint_jax.errors import ConfigError
from mint_jax.files import checkpoint_manager
from mint_jax.interop import mint_lerobot
from mint_jax.interop.openpi import (
    OpenpiCheckpointError,
    load_params,
    lookup_leaf,
    params_dir,
)
from mint_jax.models.bert import load_bert_params
from mint_jax.models.dinov2 import load_dinov2_params
from mint_jax.policy.api import load_policy
from mint_jax.policy.config import ContextConfig, PolicyConfig
from mint_jax.policy.frozen_tokenizer import check_tokenizer
from mint_jax.policy.model import build_policy
from mint_jax.policy.observation import dummy_observation


class WeightLoader(Protocol):
    def load(self, pcfg: PolicyConfig, key) -> dict:
        """The policy's parameters (host or device arrays, the tree `build_policy(pcfg).init` makes)."""


@dataclasses.dataclass(frozen=True)
class FreshInit:
    load_pretrained: bool = True  # MINT-30M: read the frozen pretrained encoders' weight files

    def load(self, pcfg: PolicyConfig, key) -> dict:
        return init_policy_params(pcfg, key, load_pretrained=self.load_pretrained)

    def describe(self) -> str:
        return "fresh init"


@dataclasses.dataclass(frozen=True)
class OpenpiWeights:
    path: str
    expert: bool = False

    def load(self, pcfg: PolicyConfig, key) -> dict:
        if pcfg.backbone != "paligemma":
            raise ConfigError(
                f"openpi weights initialise MINT-4B (backbone 'paligemma'), not backbone '{pcfg.backbone}'"
            )
        return mint4b_params_from_openpi(pcfg, self.path, key, expert=self.expert)

    def describe(self) -> str:
        return f"backbone from {self.path}" + (" (and the action expert)" if self.expert else "")


@dataclasses.dataclass(frozen=True)
class MintCheckpoint:
    path: str
    step: int | None = None

    @staticmethod
    def parse(spec: str) -> MintCheckpoint:
        """'DIR', 'DIR@STEP', 'hf://OWNER/NAME[@REVISION][@STEP]' (a last '@' part of digits is the step)."""
        spec = str(spec)
        path, at, step = spec.rpartition("@")
        if not at or (spec.startswith("hf://") and not step.isdigit()):
            return MintCheckpoint(spec, None)
        if not step.isdigit():
            raise ConfigError(f"--init-from {spec!r}: the step after '@' must be an integer")
        return MintCheckpoint(path, int(step))

    def load(self, pcfg: PolicyConfig, key) -> dict:

        params, _, ckpt_cfg, _, _ = load_policy(self.path, self.step)
        like = jax.eval_shape(lambda k: _init_fn(pcfg)(k), key)
        where = f"{self.path}" + (f"@{self.step}" if self.step is not None else "")
        if ckpt_cfg.backbone != pcfg.backbone:
            raise ConfigError(f"{where}: a '{ckpt_cfg.backbone}' policy, this run builds '{pcfg.backbone}'")
        diffs = tree_differences(params, like)
        if diffs:
            shown = "; ".join(diffs[:12]) + (f"; ... ({len(diffs) - 12} more)" if len(diffs) > 12 else "")
            raise ConfigError(
                f"--init-from {where}: its parameters are not this run's architecture ({len(diffs)} leaves differ: "
                f"{shown}); fine-tune with the architecture it was trained with (its config.json)"
            )
        return _matching(params, like, where, dtype=None)

    def describe(self) -> str:
        return f"every leaf from {self.path}" + (f" step {self.step}" if self.step is not None else "")


def random_params(shapes, seed: int):
    """Random parameters of the given shapes (`jax.eval_shape` of an init: no init compile), for speed tests and
    servers under test: norm scales 1, the rest N(0, 0.05^2), as numpy."""
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_map_with_path(
        lambda path, s: (
            np.ones(s.shape, s.dtype)
            if "scale" in jax.tree_util.keystr(path)
            else (0.05 * rng.standard_normal(s.shape)).astype(s.dtype)
        ),
        shapes,
    )


def weight_loader(
    *, openpi: str | None = None, expert: bool = False, mint: str | None = None, load_pretrained: bool = True
) -> WeightLoader:
    """The loader a run's config asks for (at most one source)."""
    if openpi and mint:
        raise ConfigError("initialise from an openpi checkpoint or from a MINT checkpoint, not both")
    if openpi:
        return OpenpiWeights(openpi, expert)
    if mint:
        return MintCheckpoint.parse(mint)
    return FreshInit(load_pretrained)


# ------------------------------------------------------------------------------ fresh
@functools.lru_cache(maxsize=8)
def _init_fn(pcfg: PolicyConfig):
    obs = dummy_observation(pcfg)
    # numpy, not jnp: this cached closure may first be built under a trace (eval_shape / an outer jit)
    tf_in = np.zeros((1, pcfg.num_action_tokens - pcfg.scales[0], pcfg.code_dim), np.float32)
    return jax.jit(lambda key: build_policy(pcfg).init(key, obs, tf_in)["params"])


def init_policy_params(pcfg: PolicyConfig, key, *, load_pretrained: bool = True):
    """Fresh parameters (one jitted init); pretrained frozen encoders are then read from their
    weight files (`load_pretrained`)."""
    params = _init_fn(pcfg)(key)
    if not load_pretrained or pcfg.backbone == "paligemma":  # MINT-4B: `OpenpiWeights`
        return params
    params, ctx = dict(params), dict(params["context"])
    if pcfg.context.text == "bert":
        ctx["text_encoder"] = load_bert_params(pcfg.context.text_encoder_path, ctx["text_encoder"])
    if "dinov2" in pcfg.context.vision:
        ctx["dinov2_encoder"] = {
            "dinov2": _matching(
                load_dinov2_params(pcfg.context.dinov2_path),
                ctx["dinov2_encoder"]["dinov2"],
                f"{pcfg.context.dinov2_path}",
            )
        }
    if "siglip" in pcfg.context.vision:
        ctx["vision_encoder"] = _matching(
            load_params(pcfg.context.vision_encoder_path, subtree=("PaliGemma", "img")),
            ctx["vision_encoder"],
            f"{pcfg.context.vision_encoder_path} PaliGemma/img",
        )
    params["context"] = ctx
    return params


def tree_differences(loaded, like, prefix: str = "") -> list[str]:
    """Every leaf where `loaded` (a checkpoint's tree) and `like` (the model's shapes) differ, as
    'path: checkpoint (shape) vs model (shape)', 'path: only in the checkpoint' or 'path: not in the checkpoint'."""
    if isinstance(like, dict) or isinstance(loaded, dict):
        if not (isinstance(like, dict) and isinstance(loaded, dict)):
            return [f"{prefix or '/'}: a {'subtree' if isinstance(loaded, dict) else 'leaf'} in the checkpoint"]
        out = []
        for k in sorted(set(like) | set(loaded), key=str):
            p = f"{prefix}/{k}"
            if k not in loaded:
                out.append(f"{p}: not in the checkpoint")
            elif k not in like:
                out.append(f"{p}: only in the checkpoint")
            else:
                out += tree_differences(loaded[k], like[k], p)
        return out
    a, b = tuple(np.shape(loaded)), tuple(like.shape)
    return [] if a == b else [f"{prefix}: checkpoint {a} vs model {b}"]


def _matching(loaded, like, where: str, dtype=np.float32):
    """`loaded` restricted to the keys of `like` (e.g. SigLIP without its unused head), shapes checked;
    cast to `dtype` (None: as stored)."""
    if isinstance(like, dict):
        missing = sorted(set(like) - set(loaded))
        if missing:
            raise ConfigError(f"{where}: missing {missing}")
        return {k: _matching(loaded[k], like[k], f"{where}/{k}", dtype) for k in like}
    if tuple(np.shape(loaded)) != tuple(like.shape):
        raise ConfigError(f"{where}: shape {np.shape(loaded)}, the model needs {tuple(like.shape)}")
    return np.asarray(loaded) if dtype is None else np.asarray(loaded, dtype)


# ------------------------------------------------------------------------------ openpi
def init_from_openpi(params, path, *, expert: bool = False) -> dict:
    """MINT-4B params with `PaliGemma/img` and the PaliGemma LLM (expert 0) replaced by a π0.5 / π0
    checkpoint's, bit for bit (kept in the dtype the checkpoint stores: float32 for π0.5's). With
    `expert=True` the `_1` action-expert leaves come from the checkpoint too (the expert must then have
    π0.5's shapes: gemma_300m with adaRMS norms). Everything else (sos, level/code projections) keeps
    `params`. A missing leaf or a shape mismatch names the path and both shapes."""
    root = f"{params_dir(path)}"
    src = load_params(path, subtree=("PaliGemma",), dtype=None)
    flat, treedef = jax.tree_util.tree_flatten_with_path(params["PaliGemma"])
    leaves = []
    for kp, old in flat:
        keys = [str(getattr(k, "key", k)) for k in kp]
        if keys[0] == "llm" and any(k.endswith("_1") for k in keys[1:]) and not expert:
            leaves.append(old)
            continue
        new = lookup_leaf(src, keys, root + ": PaliGemma")
        if tuple(np.shape(new)) != tuple(old.shape):
            raise OpenpiCheckpointError(
                f"{root}: PaliGemma/{'/'.join(keys)} has shape {tuple(np.shape(new))} in the "
                f"checkpoint, the model needs {tuple(old.shape)}"
            )
        leaves.append(np.asarray(new))
    return {**params, "PaliGemma": jax.tree_util.tree_unflatten(treedef, leaves)}


def _from_checkpoint(keys, expert: bool) -> bool:
    """Whether the MINT-4B leaf at `keys` comes from the openpi checkpoint."""
    if keys[0] != "PaliGemma":
        return False
    return expert or not (keys[1] == "llm" and any(k.endswith("_1") for k in keys[2:]))


def mint4b_params_from_openpi(pcfg, path, key, *, expert: bool = False) -> dict:
    """MINT-4B params built without materialising a random backbone: the leaves that stay fresh (MINT's heads,
    the action expert unless `expert`) come from one jitted init whose backbone outputs are dropped (XLA
    removes their computation), the rest straight from the checkpoint, bit-identical."""
    policy = build_policy(pcfg)
    obs = dummy_observation(pcfg)
    tf_in = jnp.zeros((1, pcfg.num_action_tokens - pcfg.scales[0], pcfg.code_dim), jnp.float32)
    init = lambda k: policy.init(k, obs, tf_in)["params"]  # noqa: E731
    abstract = jax.eval_shape(init, key)
    flat, treedef = jax.tree_util.tree_flatten_with_path(abstract)
    paths = [[str(getattr(k, "key", k)) for k in kp] for kp, _ in flat]
    fresh_idx = [i for i, p in enumerate(paths) if not _from_checkpoint(p, expert)]
    fresh = jax.jit(lambda k: [jax.tree.leaves(init(k))[i] for i in fresh_idx])(key)
    src = load_params(path, subtree=("PaliGemma",), dtype=None)
    root = f"{params_dir(path)}: PaliGemma"
    leaves, it = [], iter(fresh)
    for p, (_, like) in zip(paths, flat):
        if not _from_checkpoint(p, expert):
            leaves.append(np.asarray(next(it)))
            continue
        new = lookup_leaf(src, p[1:], root)
        if tuple(np.shape(new)) != tuple(like.shape):
            raise OpenpiCheckpointError(
                f"{root}/{'/'.join(p[1:])} has shape {tuple(np.shape(new))} in the "
                f"checkpoint, the model needs {tuple(like.shape)}"
            )
        leaves.append(np.asarray(new))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def convert_openpi(checkpoint, out, pcfg, *, expert: bool = False, seed: int = 0, overwrite: bool = False) -> dict:
    """`mint convert openpi`: write a MINT-4B init checkpoint at `out`, in openpi's released layout
    (`out/params` = `{"params": tree}`, `out/assets/<id>/norm_stats.json` copied) so `--init-from-openpi out`
    and `load_params(out)` read it, plus `out/mint_config.json` (the policy config and the source). The
    folder appears complete or not at all (written to a temporary sibling, then renamed)."""
    out = pathlib.Path(out).expanduser().resolve()
    if out.exists() and not overwrite:
        raise OpenpiCheckpointError(f"{out} exists (pass --overwrite to replace it)")
    src_root = params_dir(checkpoint).parent
    params = mint4b_params_from_openpi(pcfg, checkpoint, jax.random.PRNGKey(seed), expert=expert)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with ocp.PyTreeCheckpointer() as c:
        c.save(str(tmp / "params"), {"params": params})
    if (src_root / "assets").is_dir():
        shutil.copytree(src_root / "assets", tmp / "assets")
    n = sum(int(np.size(x)) for x in jax.tree.leaves(params))
    n_src = sum(int(np.size(x)) for x, p in zip(jax.tree.leaves(params), _paths(params)) if _from_checkpoint(p, expert))
    meta = {
        "policy_config": pcfg.to_dict(),
        "source": {
            "kind": "mint convert openpi",
            "checkpoint": str(src_root),
            "expert_from_checkpoint": expert,
            "seed": seed,
        },
        "params": n,
        "params_from_checkpoint": n_src,
    }
    (tmp / "mint_config.json").write_text(json.dumps(meta, indent=2))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return {"out": str(out), **meta}


def _paths(tree):
    return [[str(getattr(k, "key", k)) for k in kp] for kp, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


# ------------------------------------------------------------------------------ the authors' MINT-4B (LeRobot)
def mint4b_config_from_release(fields: dict, text_tokenizer: str | None = None) -> PolicyConfig:
    """Our MINT-4B config for a released MINT-4B (`interop/mint_lerobot.policy_fields`): π0.5's prompt with the
    256-bin state, greedy decoding's codebook intent, the release's cameras, state size, prompt length, dtype and
    token layout. Full size needs PaliGemma's SentencePiece model (`text_tokenizer`); the tiny size may use bytes."""
    if fields["paligemma"] == "pi05" and not text_tokenizer:
        raise ConfigError(
            "a full-size MINT-4B reads prompts with PaliGemma's SentencePiece tokenizer: pass --text-tokenizer "
            "PATH/paligemma_tokenizer.model (the release tokenises with google/paligemma-3b-pt-224's: the same "
            "vocabulary)"
        )
    ctx = ContextConfig(
        vision="paligemma",
        cameras=tuple(fields["cameras"]),
        image_size=(224, 224),
        patch=14,
        text="paligemma" if text_tokenizer else "bytes",
        text_encoder_path=str(text_tokenizer) if text_tokenizer else None,
        max_text_len=fields["max_text_len"],
        state_dim=fields["state_dim"],
        prompt_format="pi05",
    )
    return PolicyConfig(
        context=ctx,
        backbone="paligemma",
        paligemma=fields["paligemma"],
        expert=fields["expert"],
        scales=tuple(fields["scales"]),
        codebook_size=fields["codebook_size"],
        code_dim=fields["code_dim"],
        intent="codebook",
        start_token="learned",
        dtype="bfloat16" if fields["dtype"] == "bfloat16" else "float32",
    )


def save_policy_checkpoint(
    directory,
    params,
    tokenizer_params,
    pcfg: PolicyConfig,
    scfg,
    *,
    norm_stats=None,
    source=None,
    step: int = 0,
    overwrite: bool = False,
) -> pathlib.Path:
    """A servable policy checkpoint (items params, tokenizer, assets: what `load_policy` reads; no train state) at
    `directory`, complete or not at all (written beside it, then renamed into place)."""
    d = pathlib.Path(directory).expanduser().resolve()
    if d.exists() and (not d.is_dir() or any(d.iterdir())) and not overwrite:
        raise ConfigError(f"{d}: exists and is not empty (pass --overwrite to replace it)")
    f32 = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), t)  # noqa: E731
    assets = {
        "policy_config": pcfg.to_dict(),
        "sdat_config": scfg.to_dict(),
        "norm_stats": norm_stats,
        "source": source or {},
    }
    d.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=d.parent, prefix=f".{d.name}.tmp-"))
    try:
        mgr = checkpoint_manager(tmp / "ckpt", item_names=("params", "tokenizer", "assets"))
        args = ocp.args.Composite(
            params=ocp.args.StandardSave(f32(params)),
            tokenizer=ocp.args.StandardSave(f32(tokenizer_params)),
            assets=ocp.args.JsonSave(assets),
        )
        mgr.save(step, args=args)
        mgr.wait_until_finished()
        mgr.close()
        if d.exists():
            d.rename(tmp / "old")
        (tmp / "ckpt").rename(d)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return d


def convert_mint_lerobot(
    checkpoint,
    out,
    *,
    tokenizer=None,
    text_tokenizer: str | None = None,
    max_text_len: int | None = None,
    gripper: str = "canonical",
    allow_pickle: bool = False,
    overwrite: bool = False,
) -> dict:
    """`mint convert mint-lerobot`: the authors' released MINT-4B (a LeRobot policy folder or `hf://` repo) -> a MINT
    policy checkpoint at `out` that `Policy.load`, `mint serve` and `mint eval` read. Every check (config, each
    leaf's name and shape, the SDAT, the statistics) runs before anything is written."""
    target = pathlib.Path(out).expanduser().resolve()
    if target.exists() and (not target.is_dir() or any(target.iterdir())) and not overwrite:
        raise ConfigError(f"{target}: exists and is not empty (pass --overwrite to replace it)")
    rel = mint_lerobot.read_release(checkpoint, tokenizer=tokenizer, allow_pickle=allow_pickle)
    fields = mint_lerobot.policy_fields(rel)
    if max_text_len is not None:  # prompt positions are RoPE's: the weights hold no length
        fields = {**fields, "max_text_len": int(max_text_len)}
    pcfg = mint4b_config_from_release(fields, text_tokenizer)
    like = jax.eval_shape(_init_fn(pcfg), jax.random.PRNGKey(0))
    params = mint_lerobot.map_params(rel.state_dict, like, where=rel.files["weights"])
    tok, scfg = mint_lerobot.sdat_params(rel, gripper)
    check_tokenizer(pcfg, scfg, where=rel.files["tokenizer_config"])
    if scfg.action_dim != fields["action_dim"]:
        raise ConfigError(
            f"{rel.files['config']}: the policy's action has {fields['action_dim']} dims, its SDAT {scfg.action_dim}"
        )
    source = {
        "kind": "mint convert mint-lerobot",
        "checkpoint": str(checkpoint),
        **{f"file_{k}": v for k, v in rel.files.items()},
        "cameras": dict(zip(fields["image_keys"], fields["cameras"])),
        "gripper": gripper,
        "n_action_steps": fields["n_action_steps"],
        "action_norm_mode": rel.sdat_info.get("action_norm_mode"),
    }
    norm = mint_lerobot.norm_stats_asset(rel)
    d = save_policy_checkpoint(out, params, tok, pcfg, scfg, norm_stats=norm, source=source, overwrite=overwrite)
    n = sum(int(np.size(x)) for x in jax.tree.leaves(params))
    return {"out": str(d), "params": n, "policy_config": pcfg, "sdat_config": scfg, "source": source, "stats": norm}
