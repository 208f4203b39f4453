"""Per-layer weights for programs without layer loops.

The layer stacks (`nn.scan`: Gemma's `layers`, SigLIP's `encoderblock`, MINT-30M's `layers`) keep every layer
parameter with a leading layer axis. Unrolled (`layer_unroll` >= depth, what `Policy` runs on accelerators), layer
i reads `w[i]`, a slice that XLA:GPU materialises before each cuBLAS matmul: in MINT-4B's batch-1 program, 158
copies of whole weight matrices per call, 2.1 of its 15.3 ms of kernel time (H200, 2026-12-24,
`benchmarks/mint4b.py --trace`).

`split` gives each stacked leaf as a `Layers` tuple of its L slices (done once, when a `Policy` is built);
`restack` inside the jitted program stacks them again, and XLA folds slice(concatenate(w_0..w_L-1), i) to w_i: the
matmuls read each layer's own buffer, and neither the slices nor a stacked copy exist (`tests/test_layer_stack.py`
checks the compiled program). Measured on an H200 (2026-12-24, `bash benchmarks/gpu_mint4b.sh s`): copy kernels
2.13 -> 0.20 ms per call, but the matmuls took 7.93 -> 9.18 ms, so the batch-1 latency is unchanged within the
run-to-run spread (18.34 ms against 17.66 / 18.39 ms stacked); the program compiles in 33 s instead of 68-85 s,
which is why `Policy` splits. `restack` leaves a tree that was not split unchanged, so the programs take either form.
Split only for fully unrolled programs: with a layer loop the stacked array would be rebuilt on every call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

STACKED = ("layers", "encoderblock")  # the nn.scan modules whose parameters carry a leading layer axis


def scan_unroll(unroll, depth: int) -> int:
    """`nn.scan`'s `unroll` for a stack of `depth` layers: `unroll` (a config's `layer_unroll`) clamped to
    [1, depth] (1: a layer loop; depth: none)."""
    return min(max(int(unroll), 1), int(depth))


class Layers(tuple):
    """One stacked parameter as its per-layer arrays (a pytree node: each layer is a separate jit argument)."""


jax.tree_util.register_pytree_node(Layers, lambda t: (tuple(t), None), lambda _, c: Layers(c))


def _is_layers(x) -> bool:
    return isinstance(x, Layers)


def _map_stacked(fn, tree, stacked: bool = False):
    """`tree` with `fn` applied to every array leaf under a `STACKED` key (the others as they are)."""
    if isinstance(tree, dict):
        return {k: _map_stacked(fn, v, stacked or k in STACKED) for k, v in tree.items()}
    return fn(tree) if stacked and hasattr(tree, "shape") and tree.ndim >= 1 else tree


def depth(tree) -> int:
    """The deepest layer stack in a parameter tree (its leading axis); 0 without one."""
    depths = [0]
    _map_stacked(lambda x: depths.append(x.shape[0]), tree)
    return max(depths)


def split_if_unrolled(tree, layer_unroll: int):
    """`split(tree)` when `layer_unroll` removes every layer loop of `tree`'s stacks, else `tree` as it is."""
    d = depth(tree)
    return split(tree) if d and layer_unroll >= d else tree


def split(tree):
    """`tree` with every leaf under a `STACKED` key replaced by `Layers` of its slices along axis 0."""
    return _map_stacked(lambda x: Layers(x[i] for i in range(x.shape[0])), tree)


def restack(tree):
    """The inverse of `split`, traceable: every `Layers` stacked back along axis 0 (other leaves unchanged)."""
    return jax.tree.map(lambda x: jnp.stack(x) if _is_layers(x) else x, tree, is_leaf=_is_layers)


def is_split(tree) -> bool:
    return any(_is_layers(x) for x in jax.tree.leaves(tree, is_leaf=_is_layers))
