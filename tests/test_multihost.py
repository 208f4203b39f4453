"""2-process sharding over the 2-shard fixtures: disjoint and complete coverage, global arrays.

Each process is a real `jax.distributed` CPU process (coordinator on 127.0.0.1) with 2 fake devices.
"""

import json
import os
import socket
import subprocess
import sys

import pytest

from tests.fixtures import REPO_ROOT, rlds_path, xla_flags

pytestmark = pytest.mark.multiprocess


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_two_hosts(tmp_path, dataset, split):
    port = _free_port()
    env = {
        **os.environ,
        "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=2"),
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": str(REPO_ROOT),
    }
    procs, outs = [], []
    for pid in range(2):
        out = tmp_path / f"host{pid}.json"
        outs.append(out)
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    str(REPO_ROOT / "tests" / "multihost_worker.py"),
                    str(pid),
                    "2",
                    str(port),
                    str(dataset),
                    split,
                    str(out),
                ],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        )
    for p in procs:
        try:
            log, _ = p.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            pytest.fail("a host process hung")
        assert p.returncode == 0, log[-4000:]
    return [json.loads(o.read_text()) for o in outs]


def _all_frames(dataset, split):
    from mint_jax.data import DatasetSpec, canonical_episodes, open_dataset

    d = open_dataset(DatasetSpec(str(dataset), split=split))
    return {
        (ep["episode_id"].decode(), int(s))
        for ep in canonical_episodes(d, with_images=False).as_numpy_iterator()
        for s in ep["step"]
    }


@pytest.mark.parametrize(
    "name,split,mode",
    [
        ("libero_10_no_noops", "train", "file"),  # 2 shards, 2 hosts: one file each
        ("bridge_dataset", "train[:5]", "element"),  # sliced split: exact episode ranges per host
    ],
)
def test_two_hosts_disjoint_complete(tmp_path, name, split, mode):
    dataset = rlds_path(name)
    hosts = _run_two_hosts(tmp_path, dataset, split)
    shares = [{tuple(f) for f in h["frames"]} for h in hosts]
    for h, share in zip(hosts, shares):
        assert h["mode"] == mode
        assert len(share) == len(h["frames"]), "a host read a frame twice"
        assert share, "a host got no data"
    assert not shares[0] & shares[1], "hosts overlap"
    assert shares[0] | shares[1] == _all_frames(dataset, split), "hosts together miss frames"
    for h in hosts:
        assert h["devices"] == 4
        assert all(s == [8, 8, 7] for s in h["shapes"])  # global batch 8 = 2 hosts x 4
    # The global reduction sees both hosts' data: it equals the sum of the two local parts.
    for b in range(3):
        assert hosts[0]["global_sums"][b] == hosts[1]["global_sums"][b]
        assert hosts[0]["global_sums"][b] == pytest.approx(hosts[0]["local_sums"][b] + hosts[1]["local_sums"][b])
