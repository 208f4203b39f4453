"""`mint serve` overhead: a request's round trip over localhost against the same call in process.

What it measures
    The `mint30m_libero` policy shape (8 layers, width 256, two 224x224 cameras, a prompt, the 8-D LIBERO state;
    the released SDAT, H = 16) with random weights, served in chunk mode (every request plans, as openpi's
    LIBERO client asks). Per iteration, on the same observation (openpi's LIBERO keys, 2 x 150,528 image bytes):

        in_process_ms     `Policy.infer_chunk` (observation checks + the jitted generator + the ensembler) in this
                          process: what a user calls without a server
        round_trip_ms     openpi-client's `WebsocketClientPolicy.infer` against `mint serve` on 127.0.0.1
        transport_ms      the same client against a bare websockets server that answers each frame with a reply
                          of the real reply's size without reading it: moving the image bytes, and nothing else
        overhead_ms       round_trip - in_process - transport, per iteration: what the server adds (msgpack
                          decode, the adapter's checks, the hop to the model thread and back, the reply's encode)
        server_side_ms    the same from the server's own clock: its receive-to-sent time (`prev_total_ms`) minus
                          the policy call (`policy_timing.infer_ms`), so without the network and its noise

    The three calls of an iteration run back to back (interleaved, so a busy machine shifts all three); medians
    and 90th percentiles over `--repeats`. The goal (issue 26): overhead <= 1 ms per request. Compilation (the
    server's warm-up) is reported, never timed. Progress on stderr; stdout gets one JSON line. No TensorFlow.

Run
    python benchmarks/serve_latency.py                 # MINT-30M on this machine's CPU (or its accelerator)
    python benchmarks/serve_latency.py --quick         # the dummy sizes (64x64 images), a smoke run
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import pathlib
import platform
import statistics
import sys
import threading
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import jax  # noqa: E402
import msgpack  # noqa: E402
import numpy as np  # noqa: E402
import websockets.asyncio.server  # noqa: E402
import websockets.sync.client  # noqa: E402

from mint_jax.configs.policy import get_preset  # noqa: E402
from mint_jax.configs.tokenizer import get_preset as tokenizer_preset  # noqa: E402
from mint_jax.policy.api import Policy  # noqa: E402
from mint_jax.policy.weights import init_policy_params, random_params  # noqa: E402
from mint_jax.serve import wire  # noqa: E402
from mint_jax.serve.adapters import ObservationSpec, make_adapter  # noqa: E402
from mint_jax.serve.server import PolicyServer, ServeConfig  # noqa: E402
from mint_jax.tokenizer.config import SDATConfig  # noqa: E402
from mint_jax.tokenizer.model import SDAT  # noqa: E402

N_SETS, STATE = 3, 8


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def build_policy(quick: bool) -> Policy:
    """MINT-30M's LIBERO shape (or the dummy's), random weights, identity-like quantile statistics."""
    pcfg = get_preset("mint30m_dummy" if quick else "mint30m_libero").policy
    scfg = tokenizer_preset("sdat_dummy").sdat if quick else SDATConfig()
    key = jax.random.PRNGKey(0)
    params = random_params(jax.eval_shape(lambda k: init_policy_params(pcfg, k, load_pretrained=False), key), 1)
    tok = random_params(jax.eval_shape(SDAT(scfg).init, key, np.zeros((1, scfg.horizon, 7), np.float32))["params"], 2)

    def stats(d):
        return {"mean": [0.0] * d, "std": [1.0] * d, "q01": [-1.0] * d, "q99": [1.0] * d}

    norm = {"normalization": "quantile", "norm_stats": {"actions": stats(7), "state": stats(STATE)}, "metadata": {}}
    return Policy(jax.device_put(params), jax.device_put(tok), pcfg, scfg, norm_stats=norm, n_action_steps=5)


def observations(spec: ObservationSpec, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    h, w = spec.image_size
    return {
        "observation/image": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        "observation/state": rng.normal(size=STATE),
        "prompt": "put both the alphabet soup and the tomato sauce in the basket",
    }


@contextlib.contextmanager
def transport_server(reply: bytes):
    """A websockets server like `mint serve`'s (same options) that answers every frame with `reply`, unread."""
    started, box = threading.Event(), {}

    async def handler(conn):
        await conn.send(reply)  # the metadata frame's place
        async for _ in conn:
            await conn.send(reply)

    async def main():
        box["stop"], box["loop"] = asyncio.Event(), asyncio.get_running_loop()
        async with websockets.asyncio.server.serve(handler, "127.0.0.1", 0, compression=None, max_size=None) as s:
            box["port"] = next(iter(s.sockets)).getsockname()[1]
            started.set()
            await box["stop"].wait()

    t = threading.Thread(target=asyncio.run, args=(main(),), daemon=True)
    t.start()
    started.wait()
    try:
        yield box["port"]
    finally:
        box["loop"].call_soon_threadsafe(box["stop"].set)
        t.join()


def client(port: int):
    """openpi-client's `WebsocketClientPolicy` when installed, else the same calls over bare websockets."""
    try:
        from openpi_client.websocket_client_policy import WebsocketClientPolicy

        return WebsocketClientPolicy(host="127.0.0.1", port=port), "openpi-client"
    except ImportError:
        conn = websockets.sync.client.connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None)
        conn.recv()

        class Bare:
            def infer(self, obs):
                conn.send(wire.encode(obs))
                return wire.decode(conn.recv(), max_frame_bytes=1 << 30)

        return Bare(), "websockets + mint_jax.serve.wire"


def stats(xs) -> dict:
    xs = sorted(xs)
    return {"median": round(statistics.median(xs), 3), "p90": round(xs[int(0.9 * (len(xs) - 1))], 3)}


def measure(policy: Policy, repeats: int, warmup: int) -> dict:
    spec = ObservationSpec.of(policy)
    adapter = make_adapter("libero", spec)
    obs = [observations(spec, s) for s in range(N_SETS)]
    server = PolicyServer(policy, adapter, ServeConfig(port=0))
    t0 = time.perf_counter()
    with server.running() as port:
        compile_s = time.perf_counter() - t0
        log(f"server up on {port} (warm-up compile {compile_s:.1f} s)")
        served, client_name = client(port)
        reply = wire.encode(served.infer(obs[0]))  # a reply of the real size, for the transport server
        local = policy.session(seed=1)
        with transport_server(reply) as tport:
            bare, _ = client(tport)
            rows, server_side, prev_policy_ms = [], [], None
            for i in range(warmup + repeats):
                o = obs[i % N_SETS]
                raw = adapter.observation(o)
                t = time.perf_counter()
                local.infer_chunk(raw, n_return=policy.sdat_cfg.horizon)
                t_in = time.perf_counter() - t
                t = time.perf_counter()
                r = served.infer(o)
                t_rt = time.perf_counter() - t
                t = time.perf_counter()
                bare.infer(o)
                t_tr = time.perf_counter() - t
                if i >= warmup:
                    rows.append((1e3 * t_in, 1e3 * t_rt, 1e3 * t_tr))
                    if prev_policy_ms is not None and "prev_total_ms" in r["server_timing"]:
                        server_side.append(r["server_timing"]["prev_total_ms"] - prev_policy_ms)
                prev_policy_ms = r["policy_timing"]["infer_ms"]
    t_in, t_rt, t_tr = (list(c) for c in zip(*rows))
    return {
        "client": client_name,
        "compile_s": round(compile_s, 1),
        "frame_bytes": len(wire.encode(obs[0])),
        "reply_bytes": len(reply),
        "in_process_ms": stats(t_in),
        "round_trip_ms": stats(t_rt),
        "transport_ms": stats(t_tr),
        "overhead_ms": stats([rt - i - tr for i, rt, tr in rows]),
        "server_side_ms": stats(server_side),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="the dummy sizes (64x64 images, 2 layers)")
    p.add_argument("--repeats", type=int, default=None, help="timed iterations (default 40; --quick 20)")
    p.add_argument("--warmup", type=int, default=3)
    args = p.parse_args()
    repeats = args.repeats or (20 if args.quick else 40)
    policy = build_policy(args.quick)
    n_params = int(sum(np.size(x) for x in jax.tree.leaves(policy.params["policy"])))
    log(f"policy {'mint30m_dummy' if args.quick else 'mint30m_libero'}: {n_params / 1e6:.1f}M params")
    res = measure(policy, repeats, args.warmup)
    dev = jax.devices()[0]
    out = {
        "benchmark": "serve_latency",
        "policy": "mint30m_dummy" if args.quick else "mint30m_libero (MINT-30M, random weights)",
        "policy_params": n_params,
        "image_size": list(policy.cfg.context.image_size),
        "horizon": policy.sdat_cfg.horizon,
        "repeats": repeats,
        **res,
        "device": dev.device_kind if dev.platform != "cpu" else f"cpu ({os.cpu_count()} cores)",
        "load_avg_1min": round(os.getloadavg()[0], 2),
        "jax": jax.__version__,
        "websockets": websockets.__version__,
        "msgpack": ".".join(map(str, msgpack.version)),
        "python": platform.python_version(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
