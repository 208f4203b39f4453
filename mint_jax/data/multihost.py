"""Host-local batches -> global `jax.Array`s.

Each of n hosts reads a disjoint share of the data (`rlds.host_share`) and produces batch_size / n
examples; `jax.make_array_from_process_local_data` stitches the per-host pieces into one global array
laid out by a sharding over the mesh (mesh and sharding come from the training code, e.g.
`sharding.batch_sharding`, never from here).
String fields (dataset, episode_id, language) cannot be device arrays and stay host-local numpy.
"""

from __future__ import annotations

import jax
import numpy as np


def to_global_batch(batch: dict, sharding) -> dict:
    """Numeric leaves -> global jax.Arrays (leading axis = global batch); strings stay numpy."""

    def leaf(x):
        x = np.asarray(x)
        if x.dtype.kind in "SUO":
            return x
        return jax.make_array_from_process_local_data(sharding, x)

    return jax.tree.map(leaf, batch)
