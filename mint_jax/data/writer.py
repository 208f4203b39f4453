"""Write RLDS datasets in the on-disk TFDS format (`dataset_info.json`, `features.json`, sharded
TFRecords) from Python episodes, so that `open_rlds` / `tfds.builder_from_directory` read them like the
real releases. Used for generated demonstrations and for test datasets (including deliberately bad
ones). The folder appears atomically: written under a temporary name, then renamed.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import tempfile

import numpy as np

from mint_jax.data._tf import tf, tfds


def episode_features(
    *,
    action_dim: int = 7,
    state_dim: int = 8,
    cameras=("image", "wrist_image"),
    image_shape=(256, 256, 3),
    step_extras=None,
    metadata_extras=None,
):
    """A LIBERO-style RLDS feature tree: steps{observation{cameras..., state}, action, language, ...}.
    `step_extras` / `metadata_extras`: more {name: tfds feature} per step / in `episode_metadata`."""
    F = tfds.features
    obs = {cam: F.Image(shape=image_shape, dtype=np.uint8, encoding_format="jpeg") for cam in cameras}
    obs["state"] = F.Tensor(shape=(state_dim,), dtype=np.float32)
    return F.FeaturesDict(
        {
            "steps": F.Dataset(
                {
                    **(step_extras or {}),
                    "observation": F.FeaturesDict(obs),
                    "action": F.Tensor(shape=(action_dim,), dtype=np.float32),
                    "language_instruction": F.Text(),
                    "reward": F.Scalar(dtype=np.float32),
                    "discount": F.Scalar(dtype=np.float32),
                    "is_first": F.Scalar(dtype=np.bool_),
                    "is_last": F.Scalar(dtype=np.bool_),
                    "is_terminal": F.Scalar(dtype=np.bool_),
                }
            ),
            "episode_metadata": F.FeaturesDict({"file_path": F.Text(), **(metadata_extras or {})}),
        }
    )


def write_rlds(
    root, name: str, features, splits: dict, *, num_shards: int = 1, version: str = "1.0.0", overwrite: bool = False
) -> pathlib.Path:
    """Write `splits` ({split: [episode dict, ...]}) to `root/version/`; returns that folder.

    Each episode is a nested dict matching `features` (steps as a list of step dicts or a dict of
    [T, ...] arrays). Episodes are spread over `num_shards` files per split, in order.
    """
    root = pathlib.Path(root)
    final = root / version
    if final.exists():
        if not overwrite:
            raise FileExistsError(f"{final} exists (pass overwrite=True to replace it)")
        shutil.rmtree(final)
    root.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=root, prefix=f".{version}.tmp"))
    try:
        split_infos = []
        for split, episodes in splits.items():
            n = max(1, min(num_shards, len(episodes))) if episodes else 1
            bounds = np.linspace(0, len(episodes), n + 1).astype(int)
            template = tfds.core.naming.ShardedFileTemplate(
                data_dir=tmp, dataset_name=name, split=split, filetype_suffix="tfrecord"
            )
            lengths, nbytes = [], 0
            for i in range(n):
                path = template.sharded_filepath(shard_index=i, num_shards=n)
                with tf.io.TFRecordWriter(os.fspath(path)) as w:
                    for ep in episodes[bounds[i] : bounds[i + 1]]:
                        rec = features.serialize_example(ep)
                        nbytes += len(rec)
                        w.write(rec)
                lengths.append(int(bounds[i + 1] - bounds[i]))
            split_infos.append(
                tfds.core.SplitInfo(name=split, shard_lengths=lengths, num_bytes=nbytes, filename_template=template)
            )
        identity = tfds.core.DatasetIdentity(
            name=name, version=version, data_dir=os.fspath(root), module_name=f"mint_jax.generated.{name}"
        )
        info = tfds.core.DatasetInfo(builder=identity, features=features, split_dict=tfds.core.SplitDict(split_infos))
        info.write_to_directory(tmp)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
