"""Data presets: every preset builds a valid DataConfig; the dummy twin runs end to end."""

import pytest

from mint_jax.configs.data import PRESETS, get_preset
from mint_jax.data import Loader
from mint_jax.errors import ConfigError
from tests.fixtures import fixtures_root, rlds_path


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_are_valid(name):
    cfg = get_preset(name, data_root="/data")
    assert cfg.datasets and cfg.horizon > 0
    assert all(d.path.startswith("/data/") for d in cfg.datasets)


def test_unknown_preset():
    with pytest.raises(ConfigError, match="unknown data preset 'bridgee'"):
        get_preset("bridgee")


def test_dummy_preset_runs():
    rlds_path("libero_10_no_noops")
    cfg = get_preset("dummy", data_root=str(fixtures_root() / "rlds")).replace(normalization="none")
    batch = next(iter(Loader(cfg, process_index=0, process_count=1)))
    assert batch["actions"].shape == (4, 8, 7)
    assert batch["images"]["primary"].shape == (4, 64, 64, 3)
    assert batch["image_masks"]["wrist"].all()
