"""One process of the 2-process data-sharding test (started by tests/test_multihost.py).

usage: multihost_worker.py PROCESS_ID NUM_PROCESSES PORT DATASET SPLIT OUT_JSON
Reads this host's share of DATASET once (recording every (episode_id, step)), then builds a few
global batches with jax.make_array_from_process_local_data and reduces them across processes.
"""

import json
import sys

import jax
import numpy as np

pid, nproc, port, dataset, split, out = sys.argv[1:7]
pid, nproc = int(pid), int(nproc)
jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=nproc, process_id=pid)

from mint_jax import sharding as sh  # noqa: E402
from mint_jax.data import rlds  # noqa: E402
from mint_jax.data.config import DataConfig, DatasetSpec  # noqa: E402
from mint_jax.data.pipeline import Loader  # noqa: E402

GLOBAL_BATCH = 8
cfg = DataConfig(
    datasets=(DatasetSpec(dataset, split=split),),
    horizon=8,
    batch_size=GLOBAL_BATCH,
    actions_only=True,
    normalization="none",
    short_episodes="pad",
    shuffle=False,
    repeat=False,
)
one_pass = Loader(cfg)  # process index/count come from jax
assert (one_pass.process_index, one_pass.process_count) == (pid, nproc)
frames = []
for b in one_pass:
    assert len(b["step"]) <= GLOBAL_BATCH // nproc
    frames += [[e.decode(), int(s)] for e, s in zip(b["episode_id"], b["step"])]
_, _, mode = rlds.host_share(one_pass.datasets[0].source, pid, nproc)

mesh = sh.make_mesh(data=-1, fsdp=1)
sharding = sh.batch_sharding(mesh)
train = Loader(cfg.replace(repeat=True, shuffle=True, seed=3))
local_sums, global_sums, shapes = [], [], []
total = jax.jit(lambda x: x.astype(np.float32).sum())
for _, batch in zip(range(3), train.global_batches(sharding)):
    shapes.append(list(batch["actions"].shape))
    assert isinstance(batch["episode_id"], np.ndarray)  # strings stay host-local
    global_sums.append(float(total(batch["step"])))
    local = [s.data for s in batch["step"].addressable_shards]
    local_sums.append(float(sum(np.asarray(x).sum() for x in local)))

with open(out, "w") as f:
    json.dump(
        {
            "frames": frames,
            "mode": mode,
            "shapes": shapes,
            "local_sums": local_sums,
            "global_sums": global_sums,
            "devices": jax.device_count(),
        },
        f,
    )
jax.distributed.shutdown()
