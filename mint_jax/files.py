"""Writing files: atomic writes, the orbax checkpoint manager, matplotlib figures saved as PNG.

    atomic_write_text(path, text)          via a temporary file in the same folder + rename: a reader (or a
    atomic_write_bytes(path, data)         run killed mid-write) never sees a half-written `path`
    checkpoint_manager(directory, ...)     the orbax `CheckpointManager` every checkpoint directory uses
    fig = figure(w, h); ...; save_figure(fig, path, dpi=110)
                                           a figure on matplotlib's Agg canvas (no pyplot state, no
                                           backend switch), written atomically

matplotlib is imported inside `figure` only (slow to load; few commands plot).
"""

from __future__ import annotations

import io
import os
import pathlib
import tempfile

import orbax.checkpoint as ocp


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write via a temporary file in the same folder + rename: never a half-written `path`."""
    atomic_write_bytes(path, text.encode())


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the mode open() would
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def checkpoint_manager(
    directory, *, max_to_keep: int | None = None, create: bool = True, item_names=None
) -> ocp.CheckpointManager:
    """An orbax `CheckpointManager` over `directory` (one subfolder per step) with the named items (default
    `params` and `assets`: a tokenizer checkpoint's). Saves are atomic (orbax writes a temporary folder and
    renames it), so a half-written step is never listed."""
    opts = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager(str(directory), options=opts, item_names=tuple(item_names or ("params", "assets")))


def figure(width: float, height: float, **kwargs):
    """A matplotlib `Figure` (inches) with an Agg canvas attached: plots without pyplot's global state."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path, *, dpi: float = 100) -> pathlib.Path:
    """`fig` as a PNG at `path`, written atomically; returns the path."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    path = pathlib.Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path
