"""openpi (π0 / π0.5) checkpoints: read the parameter tree and norm stats without openpi.

    params = load_params("gs-mirror/pi05_base")            # released layout: <dir>/params
    params = load_params("ckpts/pi05_libero/exp/30000")     # training layout: <step>/params (leaves .../value)
    img = params["PaliGemma"]["img"]                        # SigLIP (mint_jax/models/siglip.py)

Both layouts hold one orbax PyTree item whose top level is `{"params": tree}`; the training layout's
leaves are nnx `State` entries ending in `value`, which are stripped. Orbax 0.11 and >= 0.12 metadata
are both read (`item_metadata.tree` vs a plain dict). Arrays come back as float32 numpy (bf16 leaves
are upcast) unless `dtype=None`.
"""

from __future__ import annotations

import functools
import json
import pathlib

import numpy as np

from mint_jax.errors import MintError


class OpenpiCheckpointError(MintError):
    pass


def params_dir(path) -> pathlib.Path:
    """The orbax `params` item folder of a checkpoint: `<dir>/params` (released or `<step>/`)."""
    p = pathlib.Path(path).expanduser().resolve()
    if (p / "params").is_dir():
        return p / "params"
    if p.name == "params" and p.is_dir():
        return p
    raise OpenpiCheckpointError(f"{p}: no openpi 'params' item (expected {p}/params, as in pi05_base or a "
                                "training step folder)")


def _metadata_tree(ckptr, p: pathlib.Path):
    def unreadable(why: str):
        import orbax.checkpoint as ocp

        return OpenpiCheckpointError(f"{p}: cannot read the orbax metadata with orbax-checkpoint "
                                     f"{getattr(ocp, '__version__', '?')} ({why}); openpi writes it with orbax "
                                     "0.11, which this reader supports, as it does >= 0.12")

    try:
        meta = ckptr.metadata(str(p))
    except Exception as e:  # a damaged or foreign _METADATA (orbax raises many types)
        raise unreadable(f"{type(e).__name__}: {str(e)[:200]}") from None
    tree = meta.item_metadata if hasattr(meta, "item_metadata") else meta  # orbax >= 0.12 | 0.11
    if tree is not None and hasattr(tree, "tree"):
        tree = tree.tree
    if tree is None or not hasattr(tree, "keys"):  # orbax >= 0.12 logs and returns None for a damaged file
        raise unreadable(f"no item metadata, got {type(tree).__name__}")
    if "params" not in tree:
        raise OpenpiCheckpointError(f"{p}: the item has no top-level 'params' (keys {sorted(tree)[:5]})")
    return tree


def _strip_value(tree):
    if isinstance(tree, dict):
        if set(tree) == {"value"} and not isinstance(tree["value"], dict):
            return tree["value"]
        return {k: _strip_value(v) for k, v in tree.items()}
    return tree


def param_shapes(path) -> dict:
    """Nested dict path -> shape (tuple) from the metadata only (nothing is read)."""
    import orbax.checkpoint as ocp

    p = params_dir(path)
    with ocp.PyTreeCheckpointer() as c:
        tree = _strip_value(_metadata_tree(c, p)["params"])

    def shapes(t):
        return {k: shapes(v) for k, v in t.items()} if isinstance(t, dict) else tuple(t.shape)

    return shapes(tree)


def load_params(path, *, subtree: tuple[str, ...] = (), dtype=np.float32) -> dict:
    """The (sub)tree of an openpi checkpoint as numpy; `subtree=("PaliGemma", "img")` reads only SigLIP."""
    import jax
    import orbax.checkpoint as ocp

    p = params_dir(path)
    with ocp.PyTreeCheckpointer() as c:
        meta = _metadata_tree(c, p)
        item = {"params": meta["params"]}
        try:
            restored = c.restore(str(p), ocp.args.PyTreeRestore(
                item=item, restore_args=jax.tree.map(lambda _: ocp.ArrayRestoreArgs(restore_type=np.ndarray), item)))
        except Exception as e:  # orbax raises many types for damaged checkpoints
            raise OpenpiCheckpointError(f"{p}: cannot restore ({type(e).__name__}: {e})") from None
    tree = _strip_value(restored["params"])
    for k in subtree:
        if k not in tree:
            raise OpenpiCheckpointError(f"{p}: no '{'/'.join(subtree)}' in the parameter tree (at '{k}': "
                                        f"keys {sorted(tree)[:8]})")
        tree = tree[k]
    if dtype is not None:
        tree = jax.tree.map(lambda a: np.asarray(a, dtype), tree)
    return tree


def load_norm_stats(path) -> dict:
    """`assets/<asset_id>/norm_stats.json` of a checkpoint -> {asset_id: norm_stats dict}."""
    root = pathlib.Path(path).expanduser().resolve()
    found = {f.parent.name: json.loads(f.read_text()) for f in sorted((root / "assets").glob("*/norm_stats.json"))}
    if not found:
        raise OpenpiCheckpointError(f"{root}/assets: no */norm_stats.json")
    return found


@functools.lru_cache(maxsize=8)
def siglip_config(path, head: bool = False):
    """SigLIPConfig read from the shapes of a checkpoint's `PaliGemma/img` (no weights read)."""
    from mint_jax.models.siglip import SigLIPConfig

    try:
        img = param_shapes(path)["PaliGemma"]["img"]
    except KeyError:
        raise OpenpiCheckpointError(f"{path}: no PaliGemma/img in the parameter tree") from None
    blk = img["Transformer"]["encoderblock"]
    kp, _, _, width = img["embedding"]["kernel"]
    depth, _, heads, _ = blk["MultiHeadDotProductAttention_0"]["query"]["kernel"]
    n = img["pos_embedding"][1]
    side = int(round(n ** 0.5))
    return SigLIPConfig(width=width, depth=depth, mlp_dim=blk["MlpBlock_0"]["Dense_0"]["kernel"][-1],
                        num_heads=heads, patch=kp, image_size=side * kp,
                        head_dim=img["head"]["kernel"][-1] if head else 0)


# ------------------------------------------------------------------------------ MINT-4B init
def _lookup(tree, keys, root: str):
    node = tree
    for i, k in enumerate(keys):
        if not isinstance(node, dict) or k not in node:
            raise OpenpiCheckpointError(f"{root}: the checkpoint has no '{'/'.join(keys[:i + 1])}' "
                                        f"(the model needs '{'/'.join(keys)}')")
        node = node[k]
    if isinstance(node, dict):
        raise OpenpiCheckpointError(f"{root}: '{'/'.join(keys)}' is a subtree in the checkpoint, an array in the model")
    return node


def init_from_openpi(params, path, *, expert: bool = False) -> dict:
    """MINT-4B params with `PaliGemma/img` and the PaliGemma LLM (expert 0) replaced by a π0.5 / π0
    checkpoint's, bit for bit (kept in the dtype the checkpoint stores: float32 for π0.5's). With
    `expert=True` the `_1` action-expert leaves come from the checkpoint too (the expert must then have
    π0.5's shapes: gemma_300m with adaRMS norms). Everything else (sos, level/code projections) keeps
    `params`. A missing leaf or a shape mismatch names the path and both shapes."""
    import jax

    root = f"{params_dir(path)}"
    src = load_params(path, subtree=("PaliGemma",), dtype=None)
    flat, treedef = jax.tree_util.tree_flatten_with_path(params["PaliGemma"])
    leaves = []
    for kp, old in flat:
        keys = [str(getattr(k, "key", k)) for k in kp]
        if keys[0] == "llm" and any(k.endswith("_1") for k in keys[1:]) and not expert:
            leaves.append(old)
            continue
        new = _lookup(src, keys, root + ": PaliGemma")
        if tuple(np.shape(new)) != tuple(old.shape):
            raise OpenpiCheckpointError(f"{root}: PaliGemma/{'/'.join(keys)} has shape {tuple(np.shape(new))} in the "
                                        f"checkpoint, the model needs {tuple(old.shape)}")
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
    import jax
    import jax.numpy as jnp

    from mint_jax.policy.model import build_policy
    from mint_jax.train.policy import dummy_observation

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
        new = _lookup(src, p[1:], root)
        if tuple(np.shape(new)) != tuple(like.shape):
            raise OpenpiCheckpointError(f"{root}/{'/'.join(p[1:])} has shape {tuple(np.shape(new))} in the "
                                        f"checkpoint, the model needs {tuple(like.shape)}")
        leaves.append(np.asarray(new))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def convert(checkpoint, out, pcfg, *, expert: bool = False, seed: int = 0, overwrite: bool = False) -> dict:
    """`mint convert openpi`: write a MINT-4B init checkpoint at `out`, in openpi's released layout
    (`out/params` = `{"params": tree}`, `out/assets/<id>/norm_stats.json` copied) so `--init-from-openpi out`
    and `load_params(out)` read it, plus `out/mint_config.json` (the policy config and the source). The
    folder appears complete or not at all (written to a temporary sibling, then renamed)."""
    import shutil

    import jax
    import orbax.checkpoint as ocp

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
    meta = {"policy_config": pcfg.to_dict(), "source": {"kind": "mint convert openpi", "checkpoint": str(src_root),
                                                        "expert_from_checkpoint": expert, "seed": seed},
            "params": n, "params_from_checkpoint": n_src}
    (tmp / "mint_config.json").write_text(json.dumps(meta, indent=2))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return {"out": str(out), **meta}


def _paths(tree):
    import jax

    return [[str(getattr(k, "key", k)) for k in kp] for kp, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]
