"""What the FSDP tests expect of `mint4b_dummy`'s state, and the reader of a layout off a checkpoint.

A layout is {'/'-joined leaf path: Leaf(spec, mesh, shape, itemsize, chunk)}, `spec` a PartitionSpec as a tuple
without trailing Nones (() = replicated), `mesh` the mesh's axis sizes. `saved_layout` reads it off an orbax item's
metadata: the sharding the saving processes' arrays carried (`leaf.sharding`), and `chunk`, the shape of the chunks
written (a shard, or the part of one that one of its replicas wrote).

The golden table `DUMMY_SPLIT` is written by hand from the dummy's shapes, not from `mint_jax/sharding.py`: with
`fsdp_min_size_mb` = 1/32 (32 KiB) the 13 weights of >= 32 KiB (float32: >= 8192 elements) are split over the
`fsdp` mesh axis (size 4) along their largest axis divisible by 4, the leading layer axis of a scanned stack
(`llm/layers/...`, size 4) excepted; each comes with its two AdamW moments (`opt_state/.../mu|nu/<path>`), so 39
of the 141 state leaves are split and the other 102 (biases, norms, small heads, `step`, `rng`, counts) replicated.
The largest leaf is 512 KiB (the embedding), so the full presets' 4 MiB would split none.
"""

from __future__ import annotations

import math
import pathlib
from typing import NamedTuple

import jax
import numpy as np
import orbax.checkpoint as ocp

from mint_jax import sharding as sh

MIN_SIZE_MB = 1 / 32  # what configs/policy.py's mint4b_dummy sets
STATE_LEAVES = 141

# param path -> (shape, the array axis split over "fsdp")
DUMMY_SPLIT = {
    "PaliGemma/llm/embedder/input_embedding": ((2048, 64), 0),  # vocab
    "PaliGemma/llm/layers/mlp/gating_einsum": ((4, 2, 64, 128), 3),  # mlp width (not the layer axis)
    "PaliGemma/llm/layers/mlp_1/gating_einsum": ((4, 2, 64, 128), 3),
    "PaliGemma/llm/layers/mlp/linear": ((4, 128, 64), 1),  # mlp width
    "PaliGemma/llm/layers/mlp_1/linear": ((4, 128, 64), 1),
    "PaliGemma/llm/layers/attn/q_einsum/w": ((4, 8, 64, 16), 2),  # model width
    "PaliGemma/llm/layers/attn/q_einsum_1/w": ((4, 8, 64, 16), 2),
    "PaliGemma/llm/layers/attn/attn_vec_einsum/w": ((4, 8, 16, 64), 3),  # model width
    "PaliGemma/llm/layers/attn/attn_vec_einsum_1/w": ((4, 8, 16, 64), 3),
    "PaliGemma/llm/layers/attn/kv_einsum/w": ((4, 2, 1, 64, 16), 3),  # model width
    "PaliGemma/llm/layers/attn/kv_einsum_1/w": ((4, 2, 1, 64, 16), 3),
    "PaliGemma/img/embedding/kernel": ((14, 14, 3, 32), 3),  # SigLIP width (14 is not divisible)
    "PaliGemma/img/pos_embedding": ((1, 256, 32), 1),  # patches
}


class Leaf(NamedTuple):
    spec: tuple
    mesh: dict
    shape: tuple
    itemsize: int
    chunk: tuple | None = None

    @property
    def nbytes(self) -> int:
        return math.prod(self.shape) * self.itemsize


def _spec(entries) -> tuple:
    entries = [None if e is None else e if isinstance(e, str) else tuple(e) for e in (entries or ())]
    while entries and entries[-1] is None:
        entries.pop()
    return tuple(entries)


def _itemsize(dtype) -> int:
    try:
        return np.dtype(dtype).itemsize
    except TypeError:  # a typed PRNG key
        return 8


def saved_layout(item_dir) -> dict[str, Leaf]:
    """The layout recorded in an orbax item (`<ckpt>/<step>/train_state`), with each leaf's saved chunk shape."""
    meta = ocp.StandardCheckpointer().metadata(pathlib.Path(item_dir)).item_metadata.tree
    out = {}
    for p, m in jax.tree_util.tree_leaves_with_path(meta, is_leaf=lambda x: hasattr(x, "sharding")):
        mesh = dict(zip(m.sharding.axis_names, (int(n) for n in m.sharding.shape)))
        out[sh.path_str(p)] = Leaf(
            _spec(m.sharding.partition_spec), mesh, tuple(m.shape), _itemsize(m.dtype), tuple(m.storage.write_shape)
        )
    return out


def split_of(path: str):
    """The param path of `DUMMY_SPLIT` that a state / params leaf path is (itself or an AdamW moment of), or None."""
    for key in DUMMY_SPLIT:
        if path in (key, f"params/{key}") or path.endswith((f"/mu/{key}", f"/nu/{key}")):
            return key
    return None


def expected_spec(path: str) -> tuple:
    key = split_of(path)
    if key is None:
        return ()
    shape, axis = DUMMY_SPLIT[key]
    return (None,) * axis + ("fsdp",)


def sharded(layout: dict[str, Leaf]) -> dict[str, tuple]:
    """{path: spec} of the leaves split over some mesh axis."""
    return {p: leaf.spec for p, leaf in layout.items() if any(e is not None for e in leaf.spec)}


def axes_count(layout: dict[str, Leaf]) -> dict[tuple, int]:
    """{(mesh axis, array axis): number of leaves split so} (for messages and reports)."""
    count: dict[tuple, int] = {}
    for spec in sharded(layout).values():
        for i, e in enumerate(spec):
            if e is not None:
                count[(e, i)] = count.get((e, i), 0) + 1
    return dict(sorted(count.items(), key=str))


def check_dummy_layout(layout: dict[str, Leaf], mesh: dict, *, state: bool = True):
    """Assert that `layout` (the train state, or with state=False the `params` item) is mint4b_dummy's FSDP layout
    on `mesh`: exactly the >= 32 KiB leaves split, each along DUMMY_SPLIT's axis, the rest replicated; in a saved
    layout, each split leaf written in chunks that lie within one shard. Returns {path: spec} of the split leaves."""
    n_params = 3 if state else 1  # a weight, and in the train state its AdamW mu and nu
    if state:
        assert len(layout) == STATE_LEAVES, len(layout)
    # independent of the table: which leaves are >= the threshold, from their shapes alone
    big = {p for p, leaf in layout.items() if leaf.nbytes >= MIN_SIZE_MB * 2**20}
    assert not [p for p, leaf in layout.items() if leaf.nbytes >= 4 * 2**20], "4 MiB would split some leaves"
    assert len(big) == n_params * len(DUMMY_SPLIT), sorted(big)
    assert {split_of(p) for p in big} == set(DUMMY_SPLIT)
    got = sharded(layout)
    assert set(got) == big, (sorted(set(got) - big), sorted(big - set(got)))
    for p, leaf in layout.items():
        assert leaf.mesh == mesh, (p, leaf.mesh)
        assert leaf.spec == expected_spec(p), (p, leaf.shape, leaf.spec)
        key = split_of(p)
        if key is not None:
            shape, axis = DUMMY_SPLIT[key]
            assert leaf.shape == shape, (p, leaf.shape)
            if leaf.chunk is not None:  # each chunk on disk lies within one shard (orbax may split a shard
                # between its replicas, the data-parallel copies, so a chunk can be smaller than a shard)
                shard = tuple(d // mesh["fsdp"] if i == axis else d for i, d in enumerate(shape))
                assert all(s % c == 0 for s, c in zip(shard, leaf.chunk)), (p, leaf.chunk, shard)
    return got
