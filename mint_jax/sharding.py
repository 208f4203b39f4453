"""The mesh and the rules that lay parameters, optimizer state and activations out on it.

Data parallelism + FSDP over a 2-D mesh with axes ("data", "fsdp"). This is the only module that
builds a mesh or names mesh axes. Model code names *logical* activation axes only
(`constrain(x_BTD, ("batch", "seq", "embed"))`); off a mesh that call does nothing.

    mesh = make_mesh(fsdp=8)                                   # (data = devices / 8, fsdp = 8)
    state, state_sh = init_sharded(init_fn, rng, mesh=mesh)    # never materialised on one device
    step = jit_train_step(train_step, state_sh, batch_sharding(mesh), mesh)
    state, metrics = step(state, batch)                        # `state` is donated

Parameter layout (`param_specs`), per leaf, by its '/'-joined path and its own shape:
  1. the first user rule (regex, `re.search` on the path) that matches gives the PartitionSpec;
  2. else a leaf under `min_size_mb` (and every leaf when the fsdp axis has size 1) is replicated;
  3. else it is split over "fsdp" along its largest axis divisible by the fsdp size. The leading
     axis of a scanned stack (paths matching `scanned`, default `layers` / `encoderblock`) is used
     only when no other axis qualifies: every scan iteration slices one layer out of the stack, and
     with that axis split the layer lives on one device, so each iteration has to broadcast a whole
     layer from its owner; split along a within-layer axis, each iteration all-gathers one layer
     from every device, which is the FSDP pattern XLA overlaps with compute. (Layer counts such as
     18 or 27 rarely divide the fsdp size anyway.)
  4. a large leaf with no divisible axis stays replicated (`bytes_per_device` shows what it costs).

The same function lays out a whole train state {params, opt_state, step, ...}: optax states mirror
the parameter shapes (mu / nu under the same dict keys), so each leaf gets the rule for its own path
and shape; scalars (step, count) are replicated.

The data axis never splits parameters (replicas across data-parallel groups); batches split their
leading axis over ("data", "fsdp"), i.e. every device holds a distinct slice of the global batch.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import re
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np
from jax.sharding import AxisType, Mesh, NamedSharding, PartitionSpec

from mint_jax.errors import ConfigError

DATA, FSDP = "data", "fsdp"
AXES = (DATA, FSDP)

# Logical activation axis -> mesh axis (or tuple of axes; None = not split). Pure DP + FSDP: only
# the batch is split; everything else is whole on every device.
LOGICAL_RULES: dict[str, Any] = {
    "batch": (DATA, FSDP),
    "seq": None,
    "embed": None,
    "heads": None,
    "kv_heads": None,
    "head_dim": None,
    "mlp": None,
    "vocab": None,
    "layers": None,
}

# Paths whose leaves carry a leading scanned-layer axis: `nn.scan` stacks named `layers` (openpi's
# Gemma, policy/transformer.py) and `encoderblock` (SigLIP, models/siglip.py).
SCANNED = r"(^|/)(layers|encoderblock)(/|$)"

Rules = Sequence[tuple[str, PartitionSpec | None]]


# ----------------------------------------------------------------------------------------- mesh


def make_mesh(data: int = -1, fsdp: int = 1, devices: Sequence[Any] | None = None) -> Mesh:
    """Mesh of shape (data, fsdp) over `devices` (default: `jax.devices()`, all processes).

    -1 for either axis means "all remaining devices". `jax.devices()` is the same list on every
    process, ordered by global device id, which keeps each GPU host's devices together; so one row
    of the mesh (an fsdp group) is one host's devices whenever fsdp divides the per-host count: the
    parameter all-gathers stay inside a host and only the data-parallel gradient reduction crosses
    hosts.
    """
    devices = list(jax.devices() if devices is None else devices)
    n = len(devices)
    if data == -1 and fsdp == -1:
        raise ConfigError("make_mesh: only one of data / fsdp can be -1")
    for name, v in (("data", data), ("fsdp", fsdp)):
        if v != -1 and v < 1:
            raise ConfigError(f"make_mesh: {name}={v} must be >= 1 or -1 (all remaining devices)")
    if data == -1 or fsdp == -1:
        known = fsdp if data == -1 else data
        if n % known:
            raise ConfigError(f"make_mesh: {'fsdp' if data == -1 else 'data'}={known} does not divide the {n} devices")
        data, fsdp = (n // known, known) if data == -1 else (known, n // known)
    if data * fsdp != n:
        raise ConfigError(f"make_mesh: data x fsdp = {data} x {fsdp} = {data * fsdp} does not equal the {n} devices")
    # Plain reshape of the process-ordered device list (deterministic on every host). Topology-aware
    # orderings (mesh_utils) only matter on TPU slices, which this project does not target yet.
    # Axis types are pinned to Auto (sharding decided by the compiler from our in/out shardings and
    # constraints): `jax.make_mesh` already defaults to Explicit axes on jax 0.10, which changes the
    # semantics of every op (shardings become part of the types); `Mesh`'s own default may follow.
    return Mesh(np.asarray(devices, dtype=object).reshape(data, fsdp), AXES, axis_types=(AxisType.Auto,) * len(AXES))


def _itemsize(dtype) -> int:
    try:
        return np.dtype(dtype).itemsize
    except TypeError:  # extended dtypes (typed PRNG keys): a threefry key is 2 x uint32
        return 8


def _axis_sizes(mesh: Mesh | Mapping[str, int]) -> dict[str, int]:
    return dict(mesh.shape) if isinstance(mesh, Mesh) else dict(mesh)


# ------------------------------------------------------------------------------ parameter rules


def path_str(path) -> str:
    """'/'-joined key path: {'a': {'b': x}} -> 'a/b'; tuples / optax states give indices / names."""
    parts = []
    for k in path:
        if isinstance(k, jax.tree_util.DictKey):
            parts.append(str(k.key))
        elif isinstance(k, jax.tree_util.GetAttrKey):
            parts.append(k.name)
        elif isinstance(k, jax.tree_util.SequenceKey):
            parts.append(str(k.idx))
        elif isinstance(k, jax.tree_util.FlattenedIndexKey):
            parts.append(str(k.key))
        else:
            parts.append(str(k))
    return "/".join(parts)


def _check_spec(what: str, shape: tuple[int, ...], spec: PartitionSpec, sizes: dict[str, int]):
    """Raise a ConfigError naming `what` unless `spec` fits `shape` on a mesh of axis `sizes`."""
    if len(spec) > len(shape):
        raise ConfigError(f"{what}: {spec} has {len(spec)} entries but the array has shape {shape}")
    for dim, entry in zip(shape, spec):
        axes = () if entry is None else (entry,) if isinstance(entry, str) else tuple(entry)
        for a in axes:
            if a not in sizes:
                raise ConfigError(f"{what}: mesh axis '{a}' is not one of {tuple(sizes)}")
        k = math.prod(sizes[a] for a in axes)
        if dim % k:
            raise ConfigError(f"{what}: {spec} splits a dimension of size {dim} (shape {shape}) into {k} parts")


def leaf_spec(
    path: str,
    shape: Sequence[int],
    itemsize: int,
    sizes: Mapping[str, int],
    *,
    min_size_mb: float = 4.0,
    rules: Rules = (),
    scanned: str | None = SCANNED,
) -> PartitionSpec:
    """The PartitionSpec of one leaf (see the module docstring for the rules, in order)."""
    shape = tuple(int(d) for d in shape)
    for pattern, spec in rules:
        if re.search(pattern, path):
            spec = PartitionSpec() if spec is None else spec
            _check_spec(f"sharding rule '{pattern}' for '{path}'", shape, spec, dict(sizes))
            return spec
    n = int(sizes.get(FSDP, 1))
    if n == 1 or not shape or math.prod(shape) * itemsize < min_size_mb * 2**20:
        return PartitionSpec()
    candidates = [i for i, d in enumerate(shape) if d % n == 0]
    if scanned is not None and len(shape) > 1 and re.search(scanned, path):
        candidates = [i for i in candidates if i != 0] or candidates  # layer axis: last resort
    if not candidates:
        return PartitionSpec()
    axis = max(candidates, key=lambda i: (shape[i], -i))  # largest; ties -> the earlier axis
    return PartitionSpec(*([None] * axis + [FSDP] + [None] * (len(shape) - axis - 1)))


def param_specs(
    tree, mesh: Mesh | Mapping[str, int], *, min_size_mb: float = 4.0, rules: Rules = (), scanned: str | None = SCANNED
):
    """Tree of PartitionSpec for `tree` (arrays or `jax.ShapeDtypeStruct`s: only shapes are read).

    `mesh` may also be a mapping of axis sizes ({"data": 8, "fsdp": 8}) to plan a layout for devices
    this machine does not have. `rules`: (regex, PartitionSpec or None = replicated) pairs tried in
    order on the '/'-joined path, before the size rules.
    """
    sizes = _axis_sizes(mesh)

    def one(path, x):
        return leaf_spec(
            path_str(path),
            np.shape(x),
            _itemsize(x.dtype),
            sizes,
            min_size_mb=min_size_mb,
            rules=rules,
            scanned=scanned,
        )

    return jax.tree_util.tree_map_with_path(one, tree)


def param_shardings(tree, mesh: Mesh, **kwargs):
    """`param_specs` as NamedShardings on `mesh` (keywords as for `param_specs`)."""
    return to_shardings(param_specs(tree, mesh, **kwargs), mesh)


def to_shardings(specs, mesh: Mesh):
    """Tree of PartitionSpec -> tree of NamedSharding on `mesh`."""
    return jax.tree.map(lambda s: NamedSharding(mesh, s), specs, is_leaf=lambda s: isinstance(s, PartitionSpec))


def bytes_per_device(tree, shardings, mesh: Mesh | Mapping[str, int] | None = None) -> int:
    """Bytes one device holds of `tree` laid out by `shardings`, from shapes only (no allocation).

    `shardings`: a tree of NamedSharding, or of PartitionSpec together with `mesh` (a Mesh or axis
    sizes). A split that does not divide a dimension evenly counts the larger (ceil) shard.
    """
    is_spec = lambda s: isinstance(s, (PartitionSpec, NamedSharding))  # noqa: E731
    leaves = jax.tree.leaves(tree)
    specs = jax.tree.leaves(shardings, is_leaf=is_spec)
    if len(leaves) != len(specs):
        raise ConfigError(f"bytes_per_device: {len(leaves)} leaves but {len(specs)} shardings")
    total = 0
    for x, s in zip(leaves, specs):
        if isinstance(s, NamedSharding):
            sizes, spec = dict(s.mesh.shape), s.spec
        else:
            if mesh is None:
                raise ConfigError("bytes_per_device: PartitionSpecs need `mesh` (a Mesh or axis sizes)")
            sizes, spec = _axis_sizes(mesh), s
        shard = list(np.shape(x))
        for i, entry in enumerate(spec):
            axes = () if entry is None else (entry,) if isinstance(entry, str) else tuple(entry)
            shard[i] = -(-shard[i] // math.prod(sizes[a] for a in axes))
        total += math.prod(shard) * _itemsize(x.dtype)
    return int(total)


def tree_bytes(tree) -> int:
    """Total bytes of a tree of arrays / ShapeDtypeStructs (unsharded)."""
    return int(sum(math.prod(np.shape(x)) * _itemsize(x.dtype) for x in jax.tree.leaves(tree)))


# --------------------------------------------------------------------- logical activation axes

_CONTEXT: contextvars.ContextVar[tuple[Mesh, Mapping[str, Any]] | None] = contextvars.ContextVar(
    "mint_jax_sharding_mesh", default=None
)


@contextlib.contextmanager
def use_mesh(mesh: Mesh, logical_rules: Mapping[str, Any] | None = None):
    """Make `constrain` apply on `mesh` while tracing inside this block (project-owned context,
    independent of jax's own mesh context, whose API differs between jax versions).

    A jitted function must be *traced* inside the block: `jit_train_step` does that for you.
    """
    token = _CONTEXT.set((mesh, LOGICAL_RULES if logical_rules is None else logical_rules))
    try:
        yield mesh
    finally:
        _CONTEXT.reset(token)


def current_mesh() -> Mesh | None:
    """The mesh of the innermost `use_mesh` block, or None."""
    ctx = _CONTEXT.get()
    return None if ctx is None else ctx[0]


def logical_spec(
    logical_axes: Sequence[str | None], mesh: Mesh, logical_rules: Mapping[str, Any] | None = None
) -> PartitionSpec:
    """Logical axis names -> PartitionSpec on `mesh` (mesh axes the mesh lacks are dropped)."""
    rules = LOGICAL_RULES if logical_rules is None else logical_rules
    entries = []
    for name in logical_axes:
        if name is None:
            entries.append(None)
            continue
        if name not in rules:
            raise ConfigError(f"unknown logical axis '{name}': known are {sorted(rules)}")
        m = rules[name]
        axes = () if m is None else (m,) if isinstance(m, str) else tuple(m)
        axes = tuple(a for a in axes if a in mesh.shape)
        entries.append(None if not axes else axes[0] if len(axes) == 1 else axes)
    return PartitionSpec(*entries)


def constrain(x, logical_axes: Sequence[str | None]):
    """`with_sharding_constraint(x, <logical_axes on the current mesh>)` inside `use_mesh`;
    returns `x` unchanged otherwise (single-device code and tests)."""
    ctx = _CONTEXT.get()
    if ctx is None:
        return x
    mesh, rules = ctx
    if len(logical_axes) != np.ndim(x):
        raise ConfigError(f"constrain: logical axes {tuple(logical_axes)} for an array of shape {np.shape(x)}")
    spec = logical_spec(logical_axes, mesh, rules)
    _check_spec(f"constrain{tuple(logical_axes)}", tuple(np.shape(x)), spec, dict(mesh.shape))
    return jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec))


# ------------------------------------------------------------------------- inputs, init, steps


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Inputs: the leading (batch) axis split over ("data", "fsdp") (the "batch" logical rule)."""
    return NamedSharding(mesh, logical_spec(("batch",), mesh))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def init_sharded(
    init_fn: Callable, *args, mesh: Mesh, min_size_mb: float = 4.0, rules: Rules = (), scanned: str | None = SCANNED
):
    """Create `init_fn(*args)` (e.g. a train state {params, opt_state, step}) directly sharded.

    Shapes come from `jax.eval_shape`; every leaf of the result gets `param_specs`' rule for its own
    path and shape; the jitted init writes each device's shard only. `args` are replicated (pass
    values identical on every process: PRNG keys, numpy arrays). Returns (state, shardings).
    """
    abstract = jax.eval_shape(init_fn, *args)
    shardings = param_shardings(abstract, mesh, min_size_mb=min_size_mb, rules=rules, scanned=scanned)
    # not traced under `use_mesh`: init runs the model on a batch-1 dummy input that the "batch"
    # constraint could not split; the out_shardings alone place the state
    state = jax.jit(init_fn, in_shardings=replicated(mesh), out_shardings=shardings)(*args)
    return state, shardings


def jit_train_step(
    step_fn: Callable, state_shardings, batch_shardings, mesh: Mesh, *, metrics_sharding=None, donate: bool = True
):
    """jit `step_fn(state, batch) -> (state, metrics)` with explicit shardings, tracing it inside
    `use_mesh(mesh)` so that the model's `constrain` calls apply. The state is donated (its buffers
    are reused for the new state: do not use the old `state` after the call). Metrics default to
    replicated."""

    def traced(state, batch):
        with use_mesh(mesh):
            return step_fn(state, batch)

    metrics_sharding = replicated(mesh) if metrics_sharding is None else metrics_sharding
    return jax.jit(
        traced,
        in_shardings=(state_shardings, batch_shardings),
        out_shardings=(state_shardings, metrics_sharding),
        donate_argnums=(0,) if donate else (),
    )
