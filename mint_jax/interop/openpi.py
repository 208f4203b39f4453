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

import jax
import numpy as np
import orbax.checkpoint as ocp

from mint_jax.errors import MintError
from mint_jax.models.siglip import SigLIPConfig


class OpenpiCheckpointError(MintError):
    pass


def params_dir(path) -> pathlib.Path:
    """The orbax `params` item folder of a checkpoint: `<dir>/params` (released or `<step>/`)."""
    p = pathlib.Path(path).expanduser().resolve()
    if (p / "params").is_dir():
        return p / "params"
    if p.name == "params" and p.is_dir():
        return p
    raise OpenpiCheckpointError(
        f"{p}: no openpi 'params' item (expected {p}/params, as in pi05_base or a training step folder)"
    )


def _metadata_tree(ckptr, p: pathlib.Path):
    def unreadable(why: str):

        return OpenpiCheckpointError(
            f"{p}: cannot read the orbax metadata with orbax-checkpoint "
            f"{getattr(ocp, '__version__', '?')} ({why}); openpi writes it with orbax "
            "0.11, which this reader supports, as it does >= 0.12"
        )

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

    p = params_dir(path)
    with ocp.PyTreeCheckpointer() as c:
        tree = _strip_value(_metadata_tree(c, p)["params"])

    def shapes(t):
        return {k: shapes(v) for k, v in t.items()} if isinstance(t, dict) else tuple(t.shape)

    return shapes(tree)


def load_params(path, *, subtree: tuple[str, ...] = (), dtype=np.float32) -> dict:
    """The (sub)tree of an openpi checkpoint as numpy; `subtree=("PaliGemma", "img")` reads only SigLIP."""

    p = params_dir(path)
    with ocp.PyTreeCheckpointer() as c:
        meta = _metadata_tree(c, p)
        item = {"params": meta["params"]}
        try:
            restored = c.restore(
                str(p),
                ocp.args.PyTreeRestore(
                    item=item, restore_args=jax.tree.map(lambda _: ocp.ArrayRestoreArgs(restore_type=np.ndarray), item)
                ),
            )
        except Exception as e:  # orbax raises many types for damaged checkpoints
            raise OpenpiCheckpointError(f"{p}: cannot restore ({type(e).__name__}: {e})") from None
    tree = _strip_value(restored["params"])
    for k in subtree:
        if k not in tree:
            raise OpenpiCheckpointError(
                f"{p}: no '{'/'.join(subtree)}' in the parameter tree (at '{k}': keys {sorted(tree)[:8]})"
            )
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

    try:
        img = param_shapes(path)["PaliGemma"]["img"]
    except KeyError:
        raise OpenpiCheckpointError(f"{path}: no PaliGemma/img in the parameter tree") from None
    blk = img["Transformer"]["encoderblock"]
    kp, _, _, width = img["embedding"]["kernel"]
    depth, _, heads, _ = blk["MultiHeadDotProductAttention_0"]["query"]["kernel"]
    n = img["pos_embedding"][1]
    side = int(round(n**0.5))
    return SigLIPConfig(
        width=width,
        depth=depth,
        mlp_dim=blk["MlpBlock_0"]["Dense_0"]["kernel"][-1],
        num_heads=heads,
        patch=kp,
        image_size=side * kp,
        head_dim=img["head"]["kernel"][-1] if head else 0,
    )


# ------------------------------------------------------------------------------ MINT-4B init
def lookup_leaf(tree, keys, root: str):
    node = tree
    for i, k in enumerate(keys):
        if not isinstance(node, dict) or k not in node:
            raise OpenpiCheckpointError(
                f"{root}: the checkpoint has no '{'/'.join(keys[: i + 1])}' (the model needs '{'/'.join(keys)}')"
            )
        node = node[k]
    if isinstance(node, dict):
        raise OpenpiCheckpointError(f"{root}: '{'/'.join(keys)}' is a subtree in the checkpoint, an array in the model")
    return node
