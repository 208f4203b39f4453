"""RLDS data layer: readers, dataset layouts, normalisation, chunking, the tf.data pipeline.

Importing this package imports TensorFlow (CPU only: GPUs are hidden from it).
"""

from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.data.dataset import OpenedDataset, canonical_episodes, open_dataset
from mint_jax.data.normalize import NormStats, Stats, normalize, unnormalize
from mint_jax.data.pipeline import Loader
from mint_jax.data.standardize import LAYOUTS, Layout, generic_layout, get_layout, to_dataset_actions

__all__ = [
    "DataConfig", "DatasetSpec", "OpenedDataset", "open_dataset", "canonical_episodes", "NormStats",
    "Stats", "normalize", "unnormalize", "Loader", "LAYOUTS", "Layout",
    "generic_layout", "get_layout", "to_dataset_actions",
]
