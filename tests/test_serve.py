"""`mint serve` against openpi's own client (openpi-client 0.1.2 from PyPI, unchanged: `WebsocketClientPolicy`,
`ActionChunkBroker`): the metadata frame, reply shapes and values (equal to the in-process `Policy` on the same
observations), intent ensembling per step and per chunk, reset, intent injection, an exact one-line error frame
for every kind of bad input, /healthz, a soak of 1,000 mixed frames from several clients after which the server
still answers correctly, and the command itself (SIGTERM / Ctrl-C stop it: exit 0 / 130).

The served checkpoint is `mint30m_dummy` with random weights (no fixture; greedy sampling, so the server's
answers are reproducible in process), written by the trainers' checkpoint writer; the server runs in a thread of
this process. Without openpi-client the tests that use it skip (fail under MINT_REQUIRE_FIXTURES=1, as in CI).
"""

import concurrent.futures
import os
import pathlib
import random
import signal
import socket
import subprocess
import sys
import urllib.request

import msgpack
import numpy as np
import pytest
import websockets.sync.client

from mint_jax.cli import main
from mint_jax.data.standardize import LIBERO, to_dataset_actions
from mint_jax.policy.api import Policy
from mint_jax.serve import wire
from mint_jax.serve.adapters import LiberoAdapter, ObservationSpec, make_adapter
from mint_jax.serve.server import HARD_LIMIT_FACTOR, PolicyServer, ServeConfig, build_server
from tests.checkpoints import random_policy_checkpoint
from tests.fixtures import REPO_ROOT, require_module, xla_flags

K, H, SIZE, STATE = 3, 8, 64, 8  # --replan-every, the dummy horizon, image side, LIBERO state
LIMIT = 256 << 10  # the test server's max_frame_bytes
PROMPT = "put the bowl on the plate"


# ------------------------------------------------------------------ the served checkpoint and server
@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> pathlib.Path:
    """A `mint train policy` workdir of `mint30m_dummy` (random weights, the LIBERO state's 8 dims)."""
    return random_policy_checkpoint(tmp_path_factory.mktemp("serve") / "run", state_dim=STATE)


@pytest.fixture(scope="module")
def served(checkpoint):
    """(server, port): the checkpoint served on a free port, greedy, K = 3, frames up to 256 KiB."""
    cfg = ServeConfig(port=0, max_frame_bytes=LIMIT)
    server = build_server(checkpoint, replan_every=K, sampling="greedy", cfg=cfg)
    with server.running() as port:
        yield server, port


@pytest.fixture(scope="module")
def openpi():
    """openpi-client's modules (skip without it; a failure under MINT_REQUIRE_FIXTURES=1)."""
    require_module("openpi_client")
    require_module("tree")  # dm-tree: ActionChunkBroker's import
    from openpi_client import action_chunk_broker, msgpack_numpy, websocket_client_policy

    return websocket_client_policy, action_chunk_broker, msgpack_numpy


def _client(openpi, port):
    return openpi[0].WebsocketClientPolicy(host="127.0.0.1", port=port)


def libero_obs(seed: int, **change) -> dict:
    """What openpi's LIBERO client sends (at the dummy's 64x64 instead of 224x224)."""
    rng = np.random.default_rng(seed)
    obs = {
        "observation/image": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8),
        "observation/wrist_image": rng.integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8),
        "observation/state": rng.normal(size=STATE),  # float64, as the client's np.concatenate gives
        "prompt": PROMPT,
    }
    obs.update(change)
    return {k: v for k, v in obs.items() if v is not None}


def raw_obs(obs: dict) -> dict:
    """The same observation as `Policy.infer` takes it."""
    return {
        "images": {"primary": obs["observation/image"], "wrist": obs["observation/wrist_image"]},
        "state": obs["observation/state"],
        "prompt": obs["prompt"],
    }


def reference(server) -> Policy:
    """An in-process session on the served model (same weights, compiled functions, greedy sampling)."""
    return server.policy.session(seed=0)


def _libero(actions):
    return to_dataset_actions(np.asarray(actions, np.float32), LIBERO)


def _error(openpi, port, obs) -> str:
    """The one-line error frame the server answers `obs` with, through openpi's client."""
    client = _client(openpi, port)
    with pytest.raises(RuntimeError) as e:
        client.infer(obs)
    head, line = str(e.value).split("\n", 1)
    assert head == "Error in inference server:" and "\n" not in line, str(e.value)
    client.infer(libero_obs(0))  # the same connection still answers
    return line


# ------------------------------------------------------------------ the Policy's per-session copy
def test_policy_sessions_share_the_model_not_the_episode(served):
    server, _ = served
    a, b = server.policy.session(seed=0), server.policy.session(seed=0)
    assert a._gen is b._gen is server.policy._gen and a.params is server.policy.params
    obs = [raw_obs(libero_obs(i)) for i in range(2 * K + 1)]
    alone = [a.infer(o) for o in obs]
    a.reset()
    mixed = []
    for o in obs:  # interleaved with another session's episode: a's actions are the same
        mixed.append(a.infer(o))
        b.infer(raw_obs(libero_obs(99)))
    np.testing.assert_array_equal(np.stack(alone), np.stack(mixed))
    assert a._ens is not b._ens and a._ens._act is b._ens._act  # own buffer, one compiled program
    # n_return: more rows of the same blend, the step still advances by n_action_steps
    c = server.policy.session(seed=0)
    full = c.infer_chunk(obs[0], n_return=H)
    assert full.shape == (H, 7) and c._ens.now == K
    np.testing.assert_array_equal(full[:K], alone[:K])


# ------------------------------------------------------------------ protocol, shapes, values
def test_metadata_frame(served, openpi):
    server, port = served
    m = _client(openpi, port).get_server_metadata()
    assert m == server.metadata
    assert {k: m[k] for k in ("policy", "checkpoint_step", "layout", "action_dim", "horizon", "n_action_steps")} == {
        "policy": "mint30m_dummy",
        "checkpoint_step": 5,
        "layout": "libero",
        "action_dim": 7,
        "horizon": H,
        "n_action_steps": K,
    }
    assert m["cameras"] == ["primary", "wrist"] and m["image_size"] == [SIZE, SIZE] and m["state_dim"] == STATE
    assert m["keys"] == ["observation/image", "observation/wrist_image", "observation/state", "prompt"]
    assert m["mode"] == "chunk" and m["ensemble"] == "intent" and m["max_frame_bytes"] == LIMIT
    assert m["mint_jax_version"] == "0.1.0"


def test_chunk_replies_equal_the_in_process_policy(served, openpi):
    """Each request plans: (H, 7) in LIBERO's convention (gripper -1 open / +1 close), the intent ensemble of
    the chunks so far, as `Policy.infer_chunk` gives in process; the session advances K steps a request."""
    server, port = served
    client, ref = _client(openpi, port), reference(server)
    for i in range(3):
        obs = libero_obs(10 + i)
        reply = client.infer(obs)
        want = _libero(ref.infer_chunk(raw_obs(obs), n_return=H))
        assert reply["actions"].shape == (H, 7) and reply["actions"].dtype == np.float32
        np.testing.assert_allclose(reply["actions"], want, rtol=1e-6, atol=1e-6)
        assert set(np.unique(reply["actions"][:, 6])) <= {-1.0, 1.0}
        assert reply["mint"] == {"step": K * (i + 1), "new_chunk": True, "injected": False, "mode": "chunk"}
        assert reply["policy_timing"]["infer_ms"] > 0 and reply["server_timing"]["infer_ms"] > 0
        assert ("prev_total_ms" in reply["server_timing"]) == (i > 0)


def test_action_chunk_broker_executes_k_actions_per_request(served, openpi):
    """openpi's `ActionChunkBroker(action_horizon=K)`: one request per K steps, the chunk's first K rows."""
    server, port = served
    broker = openpi[1].ActionChunkBroker(_client(openpi, port), action_horizon=K)
    ref, before = reference(server), server.counts["requests"]
    got, want = [], []
    for i in range(2 * K + 1):
        obs = libero_obs(20 + i)
        got.append(broker.infer(obs)["actions"])
        if i % K == 0:
            want.extend(_libero(ref.infer_chunk(raw_obs(obs), n_return=H))[:K])
    assert server.counts["requests"] - before == 3
    np.testing.assert_allclose(np.stack(got), np.stack(want[: len(got)]), rtol=1e-6, atol=1e-6)


def test_step_mode_returns_one_action_and_plans_every_k(served, openpi):
    """mode 'step': one (7,) action per request, a new chunk every K requests, blended by the intent ensembler
    exactly as `Policy.infer` blends them."""
    server, port = served
    client, ref = _client(openpi, port), reference(server)
    for i in range(2 * K + 2):
        obs = libero_obs(30 + i, **({"mode": "step"} if i == 0 else {}))
        reply = client.infer(obs)
        assert reply["actions"].shape == (7,)
        np.testing.assert_allclose(reply["actions"], _libero(ref.infer(raw_obs(obs))), rtol=1e-6, atol=1e-6)
        assert reply["mint"] == {"step": i + 1, "new_chunk": i % K == 0, "injected": False, "mode": "step"}


def test_clients_have_their_own_episodes(served, openpi):
    """Two clients interleaved in step mode: each gets what it would alone."""
    server, port = served
    a, b = _client(openpi, port), _client(openpi, port)
    ref_a, ref_b = reference(server), reference(server)
    for i in range(K + 2):
        for client, ref, seed in ((a, ref_a, 40 + i), (b, ref_b, 50 + i)):
            obs = libero_obs(seed, **({"mode": "step"} if i == 0 else {}))
            np.testing.assert_allclose(client.infer(obs)["actions"], _libero(ref.infer(raw_obs(obs))), atol=1e-6)


def test_reset_message_and_new_connection_start_a_new_episode(served, openpi):
    server, port = served
    client = _client(openpi, port)
    first = client.infer(libero_obs(60))["actions"]
    later = client.infer(libero_obs(60))["actions"]
    assert not np.array_equal(first, later)  # the ensembler blends the first chunk into the second reply
    info = {"step": 0, "new_chunk": False, "injected": False, "mode": "chunk"}
    reply = client.infer({"reset": True})
    assert reply.pop("server_timing")["infer_ms"] > 0 and reply == {"reset": True, "mint": info}
    np.testing.assert_array_equal(client.infer(libero_obs(60))["actions"], first)
    np.testing.assert_array_equal(_client(openpi, port).infer(libero_obs(60))["actions"], first)
    # reset together with an observation: reset first, then plan
    reply = client.infer(libero_obs(60, reset=True))
    np.testing.assert_array_equal(reply["actions"], first)
    assert reply["mint"]["step"] == K
    # the mode may change at an episode's start only
    assert client.infer({"reset": True, "mode": "step"})["mint"]["mode"] == "step"
    assert client.infer(libero_obs(61))["actions"].shape == (7,)
    assert (
        _error(openpi, port, libero_obs(61, mode="bogus"))
        == "error: 'mode' must be one of ['chunk', 'step'], got 'bogus'"
    )


def test_intent_injection_over_the_wire(served, openpi):
    """s1 tokens, or a demonstration chunk (LIBERO convention) whose s1 the server encodes, force the plan."""
    server, port = served
    client, ref = _client(openpi, port), reference(server)
    obs = libero_obs(70)
    free_s1 = ref.sample(ref.observation(raw_obs(obs)))["idx"][0]
    tokens = (free_s1.reshape(1) + 1) % server.policy.cfg.codebook_size  # not the token the policy would pick
    reply = client.infer({**obs, "inject_tokens": tokens})
    want = ref.infer_chunk(raw_obs(obs), forced=[tokens.reshape(1, 1)], n_return=H)
    np.testing.assert_allclose(reply["actions"], _libero(want), atol=1e-6)
    assert reply["mint"]["injected"]
    free = _libero(reference(server).infer_chunk(raw_obs(obs), n_return=H))
    assert np.abs(reply["actions"] - free).max() > 1e-5  # the forced intent changed the plan (same code: else equal)
    assert not client.infer(obs)["mint"]["injected"]  # one request's, not sticky

    demo = np.random.default_rng(0).uniform(-1, 1, (H, 7)).astype(np.float32)
    demo[:, 6] = np.where(demo[:, 6] > 0, 1.0, -1.0)  # LIBERO's gripper: -1 open, +1 close
    client, ref = _client(openpi, port), reference(server)
    reply = client.infer({**obs, "inject_actions": demo})
    canonical = demo.copy()
    canonical[:, 6] = (1 - demo[:, 6]) / 2
    s1 = ref.demo_tokens(canonical)[:1]
    want = _libero(ref.infer_chunk(raw_obs(obs), forced=s1, n_return=H))
    np.testing.assert_allclose(reply["actions"], want, atol=1e-6)

    # step mode: an injection sent between plans waits for the next request that plans
    client = _client(openpi, port)
    infos = [
        client.infer(libero_obs(80 + i, mode="step" if i == 0 else None, inject_tokens=tokens if i == 1 else None))
        for i in range(K + 1)
    ]
    got = [(r["mint"]["new_chunk"], r["mint"]["injected"]) for r in infos]
    assert got == [(True, False), (False, False), (False, False), (True, True)]


# ------------------------------------------------------------------ bad input: one clear line, nothing breaks
BAD_REQUESTS = [
    (dict(prompt=None), "error: missing key 'prompt' (the checkpoint is language-conditioned)"),
    ({"observation/state": None}, "error: missing key 'observation/state' (the checkpoint takes a state)"),
    (
        {"observation/wrist_image": None},
        "error: missing key 'observation/wrist_image' (camera 'wrist' of the checkpoint)",
    ),
    (
        {"observation/imgae": np.zeros(3)},
        "error: unknown key(s) ['observation/imgae'] (layout libero reads observation/image, "
        "observation/wrist_image, observation/state, prompt)",
    ),
    (
        {"observation/state": np.zeros(7)},
        "error: 'observation/state' has shape (7,), expected (8,) (the checkpoint's state)",
    ),
    (
        {"observation/state": np.array([0, 0, np.nan, 0, 0, np.inf, 0, 0])},
        "error: 'observation/state' has NaN/inf at index [2, 5]",
    ),
    (  # openpi's client packs string arrays; the server refuses them
        {"observation/state": np.array(["a"] * 8)},
        "error: encoded array: dtype '<U1' (unicode) is not allowed (bool, int, uint, float only)",
    ),
    (
        {"observation/state": np.zeros(8, bool)},
        "error: 'observation/state' must be a numeric array (8,), got an array of dtype bool and shape (8,)",
    ),
    (
        {"observation/image": np.zeros((SIZE, SIZE, 3), np.float32)},
        "error: 'observation/image' has dtype float32, expected uint8 (pixels 0..255)",
    ),
    (
        {"observation/image": np.zeros((SIZE, SIZE), np.uint8)},
        "error: 'observation/image' has shape (64, 64), expected (64, 64, 3) (height, width, RGB)",
    ),
    (
        {"observation/image": np.zeros((224, 224, 3), np.uint8)},
        "error: 'observation/image' is 224x224, the checkpoint takes 64x64 "
        "(resize on the client, or serve with --resize)",
    ),
    ({"observation/image": "pixels"}, "error: 'observation/image' must be a uint8 image array (H, W, 3), got str"),
    ({"prompt": 3}, "error: 'prompt' must be a string, got int"),
    (
        {"prompt": "x" * 97},
        "error: language instruction 0 is 97 bytes, the policy's context holds max_text_len=96: " + repr("x" * 80),
    ),
    ({"reset": "yes"}, "error: 'reset' must be true or false, got str"),
    ({"inject_tokens": np.array([64])}, "error: 'inject_tokens' has tokens outside 0..63"),
    ({"inject_tokens": np.array([1, 2])}, "error: 'inject_tokens' has shape (2,), expected (1,) (scale 1's tokens)"),
    ({"inject_tokens": np.array([0.5])}, "error: 'inject_tokens' must be an int array, got an array of dtype float64"),
    (
        {"inject_actions": np.zeros((4, 7))},
        "error: 'inject_actions' has shape (4, 7), expected (8, 7) (one chunk)",
    ),
    ({"inject_scales": 2}, "error: 'inject_scales' needs 'inject_actions'"),
]


@pytest.mark.parametrize("change,message", BAD_REQUESTS, ids=[m[7:40] for _, m in BAD_REQUESTS])
def test_bad_observation_gets_one_error_line(served, openpi, change, message):
    _, port = served
    assert _error(openpi, port, libero_obs(0, **change)) == message


def _raw(port):
    """A bare websockets connection (for frames openpi's client cannot make); the metadata frame read."""
    conn = websockets.sync.client.connect(f"ws://127.0.0.1:{port}", compression=None, max_size=None)
    msgpack.unpackb(conn.recv())
    return conn


def _array(**kw) -> dict:
    a = {b"__ndarray__": True, b"data": b"\0" * 8, b"dtype": "<f4", b"shape": [2]}
    a.update({k.encode(): v for k, v in kw.items()})
    return a


BAD_FRAMES = [
    (b"\xc1", "error: malformed msgpack frame: not msgpack (invalid type byte)"),
    (b"\x92\x01", "error: malformed msgpack frame: Unpack failed: incomplete input"),
    (b"\x01\x02", "error: malformed msgpack frame: the frame holds more than one msgpack object"),
    (b"\x91" * 5000 + b"\x00", "error: malformed msgpack frame: msgpack nesting too deep"),
    (msgpack.packb([1, 2]), "error: a request must be a msgpack map (dict), got list"),
    (msgpack.packb({1: 2}), "error: malformed msgpack frame: int is not allowed for map key when strict_map_key=True"),
    (msgpack.packb({"a": msgpack.ExtType(3, b"x")}), "error: msgpack extension type 3 is not allowed"),
    (
        msgpack.packb({"observation/state": _array(dtype="|O", data=b"\0" * 16)}),
        "error: encoded array: dtype '|O' (object) is not allowed (bool, int, uint, float only)",
    ),
    (
        msgpack.packb({"observation/state": _array(dtype="<c8")}),
        "error: encoded array: dtype '<c8' (complex) is not allowed (bool, int, uint, float only)",
    ),
    (
        msgpack.packb({"observation/state": _array(dtype="[('a', '<i4')]")}),
        "error: encoded array: unknown dtype \"[('a', '<i4')]\"",
    ),
    (
        msgpack.packb({"observation/state": _array(shape=[3])}),
        "error: encoded array: shape (3,) of dtype <f4 needs 12 bytes, data has 8",
    ),
    (
        msgpack.packb({"observation/state": _array(shape=[-1])}),
        "error: encoded array: 'shape' must be a list of at most 32 ints >= 0, got [-1]",
    ),
    (
        msgpack.packb({"s": {b"__npgeneric__": True, b"data": 300, b"dtype": "|u1"}}),
        "error: encoded scalar: 300 does not fit dtype |u1",
    ),
    ("hello", "error: expected a binary frame (msgpack), got a text frame"),
    (b"\0" * (LIMIT + 1), f"error: frame of {LIMIT + 1} bytes exceeds the server's limit of {LIMIT} bytes"),
]


@pytest.mark.parametrize("frame,message", BAD_FRAMES, ids=[m[7:40] for _, m in BAD_FRAMES])
def test_bad_frame_gets_one_error_line(served, openpi, frame, message):
    _, port = served
    conn = _raw(port)
    conn.send(frame)
    assert conn.recv() == message
    conn.send(openpi[2].packb(libero_obs(0)))  # the connection still answers
    assert openpi[2].unpackb(conn.recv())["actions"].shape == (H, 7)
    conn.close()


def test_a_frame_beyond_the_hard_limit_closes_only_that_connection(served, openpi):
    _, port = served
    other, conn = _client(openpi, port), _raw(port)
    conn.send(b"\0" * (HARD_LIMIT_FACTOR * LIMIT + 1))
    with pytest.raises(websockets.exceptions.ConnectionClosedError) as e:
        conn.recv()
    assert e.value.rcvd.code == 1009  # message too big, unread
    assert other.infer(libero_obs(0))["actions"].shape == (H, 7)


def test_a_client_gone_mid_request_leaves_the_others_served(served, openpi):
    server, port = served
    other, gone = _client(openpi, port), _raw(port)
    before = dict(server.counts)
    gone.send(openpi[2].packb(libero_obs(0)))
    gone.close_socket()  # no close handshake, the reply unread
    assert other.infer(libero_obs(1))["actions"].shape == (H, 7)
    assert server.counts["requests"] - before["requests"] == 2 and server.counts["errors"] == before["errors"]


def test_healthz(served):
    _, port = served
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
        assert r.status == 200 and r.read() == b"OK\n"


# ------------------------------------------------------------------ soak
def _soak_frame(kind: str, rng: random.Random, pack) -> bytes | str:
    obs = libero_obs(rng.randrange(1000))
    if kind == "malformed":
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
    if kind == "oversized":
        return b"\x81" + b"\0" * (LIMIT + rng.randrange(1, LIMIT))
    if kind == "dtype":
        obs["observation/image"] = obs["observation/image"].astype(rng.choice([np.float32, np.int16, np.float64]))
    if kind == "missing":
        del obs[rng.choice(sorted(obs))]
    return pack(obs)


def _soak_worker(port: int, seed: int, n: int, pack, unpack) -> dict:
    rng, counts = random.Random(seed), {}
    kinds = ["valid", "malformed", "oversized", "dtype", "missing", "disconnect"]
    conn = _raw(port)
    for _ in range(n):
        kind = rng.choices(kinds, weights=[3, 2, 1, 2, 2, 1])[0]
        counts[kind] = counts.get(kind, 0) + 1
        if kind == "disconnect":  # a request, then gone before the reply
            gone = _raw(port)
            gone.send(_soak_frame("valid", rng, pack))
            gone.close_socket()
            continue
        conn.send(_soak_frame(kind, rng, pack))
        reply = conn.recv()
        if kind == "valid":
            assert unpack(reply)["actions"].shape == (H, 7), reply
        else:
            assert isinstance(reply, str) and reply.startswith("error: ") and "\n" not in reply, (kind, reply)
    conn.close()
    return counts


def test_soak_of_1000_mixed_frames_from_several_clients(served, openpi):
    """4 clients x 250 frames: valid, malformed, oversized, wrong dtypes, missing keys, disconnects mid-request;
    every frame gets its answer, and afterwards a new client gets exactly what the policy gives in process."""
    server, port = served
    pack, unpack = openpi[2].packb, openpi[2].unpackb
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        jobs = [pool.submit(_soak_worker, port, seed, 250, pack, unpack) for seed in range(4)]
        counts = [j.result(timeout=300) for j in jobs]
    total = {k: sum(c.get(k, 0) for c in counts) for k in counts[0]}
    assert sum(total.values()) == 1000 and min(total.values()) > 20, total
    obs = libero_obs(7)
    want = _libero(reference(server).infer_chunk(raw_obs(obs), n_return=H))
    np.testing.assert_allclose(_client(openpi, port).infer(obs)["actions"], want, atol=1e-6)


# ------------------------------------------------------------------ pieces on their own
def test_wire_round_trip_and_openpi_compatibility(openpi):
    msg = {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "b": np.float32(2.5), "c": [1, "x"], "d": {"e": True}}
    for frame in (wire.encode(msg), openpi[2].packb(msg)):
        back = wire.decode(frame)
        np.testing.assert_array_equal(back["a"], msg["a"])
        assert back["a"].dtype == np.int16 and back["b"] == np.float32(2.5) and back["b"].dtype == np.float32
        assert back["c"] == [1, "x"] and back["d"] == {"e": True}
    out = openpi[2].unpackb(wire.encode({"actions": np.ones((8, 7), np.float32)}))
    assert out["actions"].dtype == np.float32 and out["actions"].shape == (8, 7)
    with pytest.raises(wire.WireError, match="cannot send dtype object"):
        wire.encode({"x": np.array([None])})


def test_adapter_resize_and_generic_layout(served):
    server, _ = served
    spec = ObservationSpec.of(server.policy)
    assert spec == ObservationSpec(("primary", "wrist"), (SIZE, SIZE), STATE, True, True)
    big = np.zeros((224, 224, 3), np.uint8)
    big[:112] = 255
    obs = libero_obs(0, **{"observation/image": big})
    raw = make_adapter("libero", spec, resize=True).observation(obs)
    img = raw["images"]["primary"]
    assert img.shape == (SIZE, SIZE, 3) and img[:30].min() == 255 and img[34:].max() == 0
    generic = make_adapter("generic", spec)
    r = generic.observation({**raw_obs(libero_obs(0)), "image_masks": {"wrist": False}})
    assert r["image_masks"] == {"wrist": np.array([False])} and r["prompt"] == PROMPT
    np.testing.assert_array_equal(generic.actions_out(np.eye(7)[6]), np.eye(7)[6])  # canonical units
    with pytest.raises(Exception, match=r"'images' has unknown camera\(s\) \['side'\]"):
        generic.observation({**raw_obs(libero_obs(0)), "images": {"side": big}})


def test_generic_layout_served_in_step_mode(served, openpi):
    """The project's own layout: images / image_masks / state / prompt in, canonical actions out; a server
    whose connections start in step mode (on the served model: no second compile)."""
    policy = served[0].policy
    srv = PolicyServer(policy, make_adapter("generic", ObservationSpec.of(policy)), ServeConfig(port=0, mode="step"))
    with srv.running() as port:
        client, ref = _client(openpi, port), reference(srv)
        assert client.get_server_metadata()["keys"] == ["images", "image_masks", "state", "prompt"]
        for i in range(K + 1):
            raw = raw_obs(libero_obs(90 + i))
            np.testing.assert_allclose(client.infer(raw)["actions"], ref.infer(raw), atol=1e-6)


class _BuggyAdapter(LiberoAdapter):
    def observation(self, msg):
        return 1 / 0


@pytest.mark.parametrize("debug", [False, True])
def test_a_bug_answers_one_line_and_the_traceback_only_with_debug(served, openpi, debug, caplog):
    policy = served[0].policy
    srv = PolicyServer(
        policy, _BuggyAdapter(ObservationSpec.of(policy)), ServeConfig(port=0, warmup=False, debug=debug)
    )
    with srv.running() as port:
        conn = _raw(port)
        conn.send(openpi[2].packb(libero_obs(0)))
        text = conn.recv()
        conn.close()
    first, *rest = text.split("\n")
    assert first == "internal error: ZeroDivisionError: division by zero"
    assert bool(rest) == debug and ("Traceback (most recent call last):" in text) == debug
    assert "Traceback" in caplog.text  # the server's log has it either way


# ------------------------------------------------------------------ the command
def test_serve_command_refuses_a_bad_checkpoint_or_a_taken_port(checkpoint, tmp_path, capsys):
    def error_line():
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mint: error: ") and "Traceback" not in err[0], err
        return err[0]

    assert main(["serve", "--checkpoint", str(tmp_path / "none"), "--port", "0"]) == 2
    assert str(tmp_path / "none") in error_line()
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["serve", "--checkpoint", str(checkpoint), "--port", str(port), "--no-warmup"]) == 2
    assert error_line() == f"mint: error: cannot listen on 127.0.0.1:{port} (Address already in use)"


@pytest.mark.parametrize("sig,status", [(signal.SIGTERM, 0), (signal.SIGINT, 130)], ids=["SIGTERM", "SIGINT"])
def test_serve_command_listens_and_stops_on_a_signal(checkpoint, sig, status):
    """`mint serve` prints where it listens, answers /healthz, and a signal closes it gracefully."""
    env = {**os.environ, "XLA_FLAGS": xla_flags(), "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-m", "mint_jax.cli", "serve", "--checkpoint", str(checkpoint), "--port", "0"]
    proc = subprocess.Popen(
        cmd + ["--no-warmup"], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        line = proc.stdout.readline()
        assert line.startswith("mint: serving mint30m_dummy (step 5) on ws://127.0.0.1:"), (line, proc.stderr.read())
        port = int(line.split("ws://127.0.0.1:")[1].split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=10) as r:
            assert r.read() == b"OK\n"
        proc.send_signal(sig)
        assert proc.wait(timeout=60) == status
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert "mint: server stopped" in proc.stderr.read()
