"""The one place that imports TensorFlow.

TensorFlow is only the input pipeline: it must never claim a GPU (JAX owns the accelerators), and its
C++ start-up chatter is silenced so progress bars and errors stay readable.
"""

import os

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import tensorflow as tf  # noqa: E402
import tensorflow_datasets as tfds  # noqa: E402

try:  # Hide every GPU from TF before any op runs; harmless on CPU-only builds.
    tf.config.set_visible_devices([], "GPU")
except RuntimeError:  # TF already initialised its devices (someone imported it first).
    if tf.config.get_visible_devices("GPU"):
        raise RuntimeError(
            "TensorFlow was initialised with a visible GPU before mint_jax.data could hide it; "
            "import mint_jax.data before running any TensorFlow op"
        ) from None

tfds.disable_progress_bar()

AUTOTUNE = tf.data.AUTOTUNE

__all__ = ["tf", "tfds", "AUTOTUNE"]
