"""`PolicyTrainConfig.fsdp_min_size_mb` and the layout it gives `mint4b_dummy` (no devices needed: the layout is
planned from the abstract state for axis sizes {data 2, fsdp 4}, as `FsdpPlacement` plans it on a mesh).

The trainer's real layout, read off its checkpoints, is checked by tests/test_mint4b_sharded.py (1 process) and
tests/test_multihost_train.py (2 processes); the golden table is in tests/fsdp_layout.py."""

import math

import jax
import pytest

from mint_jax import sharding as sh
from mint_jax.configs.policy import PRESETS, get_preset
from mint_jax.errors import ConfigError
from mint_jax.train.config import PolicyTrainConfig
from mint_jax.train.policy import init_train_state
from tests import fsdp_layout as fl

MESH = {"data": 2, "fsdp": 4}


def test_fsdp_min_size_mb_field():
    assert PolicyTrainConfig.__dataclass_fields__["fsdp_min_size_mb"].default == 4.0
    assert get_preset("mint4b_dummy").fsdp_min_size_mb == fl.MIN_SIZE_MB
    for name in PRESETS:  # the full-size presets keep 4 MiB
        if "dummy" not in name:
            assert get_preset(name).fsdp_min_size_mb == 4.0, name
    cfg = get_preset("mint4b_dummy")
    assert cfg.replace(fsdp_min_size_mb=0).fsdp_min_size_mb == 0  # 0: split every leaf that has a divisible axis
    for bad in (-1, float("nan")):
        with pytest.raises(ConfigError, match="fsdp_min_size_mb must be >= 0"):
            cfg.replace(fsdp_min_size_mb=bad)


def _planned(abstract, min_size_mb):
    specs = sh.param_specs(abstract, MESH, min_size_mb=min_size_mb)
    flat = dict(jax.tree_util.tree_leaves_with_path(specs, is_leaf=lambda s: isinstance(s, sh.PartitionSpec)))
    return {
        sh.path_str(p): fl.Leaf(fl._spec(flat[p]), MESH, tuple(x.shape), fl._itemsize(x.dtype))
        for p, x in jax.tree_util.tree_leaves_with_path(abstract)
    }


def test_mint4b_dummy_plan_splits_39_of_141_leaves():
    cfg = get_preset("mint4b_dummy")
    abstract = init_train_state(cfg, abstract=True)
    layout = _planned(abstract, cfg.fsdp_min_size_mb)
    split = fl.check_dummy_layout(layout, MESH)
    assert len(split) == 39 and len(layout) - len(split) == 102
    assert fl.axes_count(layout) == {("fsdp", 0): 3, ("fsdp", 1): 9, ("fsdp", 2): 6, ("fsdp", 3): 21}
    # the old fixed threshold (4 MiB) splits nothing of this preset: the check above would fail
    assert max(leaf.nbytes for leaf in layout.values()) == 512 * 2**10 < 4 * 2**20
    old = _planned(abstract, 4.0)
    assert fl.sharded(old) == {}
    with pytest.raises(AssertionError):  # the checks the trainer's checkpoints go through
        fl.check_dummy_layout(old, MESH)
    assert math.prod(fl.DUMMY_SPLIT["PaliGemma/llm/embedder/input_embedding"][0]) * 4 == 512 * 2**10
