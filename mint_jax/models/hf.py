"""HF safetensors state dicts -> our nested parameter trees (shared by the BERT and DINOv2 loaders)."""

from __future__ import annotations

import pathlib

import numpy as np


def load_nested(path, key_to_path, error_cls, what: str) -> dict:
    """`path/model.safetensors` -> nested dict. `key_to_path(key)` gives the tree path (last element
    the leaf name) or None to skip; 'kernel' leaves are transposed from torch's layout (Linear (O, I)
    -> (I, O); Conv2d (O, I, kh, kw) -> (kh, kw, I, O)). Arrays come back float32."""
    from safetensors.numpy import load_file

    f = pathlib.Path(path) / "model.safetensors"
    if not f.exists():
        raise error_cls(f"{f}: no such file (a HF {what} folder needs model.safetensors + config.json)")
    tree: dict = {}
    for key, arr in load_file(str(f)).items():
        p = key_to_path(key)
        if p is None:
            continue
        a = np.asarray(arr, np.float32)
        if p[-1] == "kernel":
            a = a.transpose(2, 3, 1, 0) if a.ndim == 4 else a.T
        node = tree
        for k in p[:-1]:
            node = node.setdefault(k, {})
        node[p[-1]] = a
    return tree
