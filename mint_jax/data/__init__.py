"""RLDS data layer: readers (LeRobot datasets through an RLDS copy), dataset layouts, normalisation, chunking, the
tf.data pipeline.

The pipeline modules import TensorFlow (CPU only: GPUs are hidden from it); they are loaded on first
use, so `mint_jax.data.normalize` / `config` (numpy only) can be used at inference without TF.
"""

import importlib

_EXPORTS = {
    "DataConfig": "config",
    "DatasetSpec": "config",
    "OpenedDataset": "dataset",
    "open_dataset": "dataset",
    "canonical_episodes": "dataset",
    "open_lerobot": "lerobot",
    "NormStats": "normalize",
    "Stats": "normalize",
    "normalize": "normalize",
    "unnormalize": "normalize",
    "Loader": "pipeline",
    "LAYOUTS": "standardize",
    "Layout": "standardize",
    "generic_layout": "standardize",
    "get_layout": "standardize",
    "to_dataset_actions": "standardize",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"mint_jax.data.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'mint_jax.data' has no attribute '{name}'")
