"""The policy behind an openpi-compatible websocket server (`mint serve`).

    server = build_server("runs/mint30m", layout="libero", replan_every=4)    # or PolicyServer(policy, ...)
    server.run()                                   # blocks; SIGTERM or Ctrl-C stops it gracefully
    with server.running() as port: ...             # in a background thread (tests, benchmarks)

Protocol (that of openpi's `WebsocketPolicyServer`, which `openpi_client.WebsocketClientPolicy` speaks):

1. on connect the server sends one binary frame, the metadata map (`server_metadata`);
2. every binary request frame (msgpack-numpy, `wire.py`) gets one binary reply frame: the session's reply
   (`session.py`: "actions", "policy_timing", "mint") plus "server_timing" {"infer_ms", "prev_total_ms"}
   (openpi's keys: the request's time on the model thread; the previous request's receive-to-sent time);
3. a request that fails gets a text frame of one line, "error: <what is wrong, naming the key>" (or
   "internal error: ..." for a bug in mint_jax: its traceback goes to the log, and with `debug` into the
   frame too); the connection stays open and the session is unchanged;
4. an HTTP GET of /healthz answers 200 "OK\\n".

Safety: binds 127.0.0.1 unless told otherwise; never unpickles; a frame over `max_frame_bytes` gets an
error frame (up to `HARD_LIMIT_FACTOR` times that size the frame is read and dropped; a larger one makes
websockets close that connection, code 1009 "message too big", without reading it); every connection has
its own session (`Policy.session`: own ensembler, shared weights and compiled functions); one model
thread runs all policy calls in arrival order, so the event loop keeps serving the other clients.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import http
import itertools
import logging
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import websockets
import websockets.asyncio.server

from mint_jax import __version__
from mint_jax.errors import ConfigError, MintError
from mint_jax.policy import ensemble as ens
from mint_jax.policy.api import Policy, load_policy
from mint_jax.policy.decode import SamplingConfig
from mint_jax.serve import wire
from mint_jax.serve.adapters import Adapter, ObservationSpec, make_adapter
from mint_jax.serve.session import CONTROLS, MODES, Session, warm_up

log = logging.getLogger("mint_jax.serve")
HARD_LIMIT_FACTOR = 2  # frames up to 2x the limit are read and answered with an error frame


@dataclasses.dataclass(frozen=True)
class ServeConfig:
    """How the server listens and answers (the policy's own settings are `build_server`'s)."""

    host: str = "127.0.0.1"
    port: int = 8000  # 0: a free port (`PolicyServer.port` once started)
    mode: str = "chunk"  # a new session's mode (`session.py`)
    max_frame_bytes: int = wire.DEFAULT_MAX_FRAME_BYTES
    debug: bool = False  # tracebacks of internal errors in the error frame
    seed: int = 0  # connection i samples with seed + i
    warmup: bool = True  # compile before binding the port

    def __post_init__(self):
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"port {self.port} must be in 0..65535")
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.max_frame_bytes < 1024:
            raise ConfigError(f"max_frame_bytes {self.max_frame_bytes} must be >= 1024")


def server_metadata(policy: Policy, adapter: Adapter, cfg: ServeConfig, source: dict | None = None) -> dict:
    """The map sent on connect: what the client must send and what it gets back."""
    source = source or {}
    spec = adapter.spec
    return {
        "policy": str(source.get("preset", "unknown")),
        "checkpoint_step": source.get("step"),
        "layout": adapter.name,
        "keys": list(adapter.keys()),
        "controls": list(CONTROLS),
        "cameras": list(spec.cameras),
        "image_size": list(spec.image_size),
        "state_dim": spec.state_dim,
        "takes_prompt": spec.takes_prompt,
        "action_dim": policy.sdat_cfg.action_dim,
        "horizon": policy.sdat_cfg.horizon,
        "n_action_steps": policy.n_action_steps,
        "mode": cfg.mode,
        "ensemble": policy.ensemble_cfg.mode if policy.ensemble_cfg else "none",
        "sampling": policy.sampling.method,
        "scales": list(policy.cfg.scales),
        "codebook_size": policy.cfg.codebook_size,
        "max_frame_bytes": cfg.max_frame_bytes,
        "mint_jax_version": __version__,
    }


class ServeError(MintError):
    """The server cannot start (e.g. its port is taken)."""


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


class PolicyServer:
    """Serves one policy to any number of websocket clients (see the module docstring)."""

    def __init__(self, policy: Policy, adapter: Adapter, cfg: ServeConfig = ServeConfig(), source: dict | None = None):
        self.policy, self.adapter, self.cfg = policy, adapter, cfg
        self.metadata = server_metadata(policy, adapter, cfg, source)
        self._metadata_frame = wire.encode(self.metadata)
        self._ids = itertools.count()
        self.port: int | None = None
        self.counts = {"connections": 0, "requests": 0, "errors": 0}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._worker: ThreadPoolExecutor | None = None

    # ------------------------------------------------------------------ life cycle
    async def serve(self, ready: Callable[[int], None] | None = None, stop: asyncio.Event | None = None) -> None:
        """Warm up, listen until `stop` is set (or `self.stop()`), then close every connection (code 1001)."""
        self._loop, self._stop = asyncio.get_running_loop(), stop or asyncio.Event()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mint-serve-model")
        try:
            if self.cfg.warmup:
                secs = await self._loop.run_in_executor(self._worker, warm_up, self.policy, self.adapter)
                log.info("compiled in %.1f s", secs)
            try:
                server = await websockets.asyncio.server.serve(
                    self._connection,
                    self.cfg.host,
                    self.cfg.port,
                    compression=None,
                    max_size=HARD_LIMIT_FACTOR * self.cfg.max_frame_bytes,
                    max_queue=2,  # frames read ahead per connection (a client sends one request at a time)
                    process_request=self._http,
                )
            except OSError as e:  # address in use, not this machine's, no permission
                why = os.strerror(e.errno) if e.errno else str(e)
                raise ServeError(f"cannot listen on {self.cfg.host}:{self.cfg.port} ({why})") from None
            async with server:
                self.port = next(iter(server.sockets)).getsockname()[1]
                if ready is not None:
                    ready(self.port)
                await self._stop.wait()
        finally:
            self._worker.shutdown(wait=True)

    def stop(self) -> None:
        """Ask a running server to shut down (from any thread)."""
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)

    def run(self, ready: Callable[[int], None] | None = None) -> int | None:
        """Serve in this (the main) thread until SIGTERM or SIGINT; returns the signal's number. A second
        signal exits at once (status 128 + signal), e.g. during a long warm-up compile."""

        async def main():
            stop, got = asyncio.Event(), []
            loop = asyncio.get_running_loop()

            def on_signal(sig):
                if got:
                    log.warning("second %s: exiting now", signal.Signals(sig).name)
                    os._exit(128 + sig)
                log.info("%s: closing the connections", signal.Signals(sig).name)
                got.append(sig)
                stop.set()

            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, on_signal, sig)
            await self.serve(ready, stop)
            return got[0] if got else None

        return asyncio.run(main())

    @contextlib.contextmanager
    def running(self):
        """Serve in a background thread; yields the port, stops the server on exit."""
        started, failed = threading.Event(), []

        def target():
            try:
                asyncio.run(self.serve(ready=lambda _: started.set()))
            except BaseException as e:  # reported to the caller below
                failed.append(e)
                started.set()

        thread = threading.Thread(target=target, name="mint-serve", daemon=True)
        thread.start()
        started.wait()
        if failed:
            raise failed[0]
        try:
            yield self.port
        finally:
            self.stop()
            thread.join()

    # ------------------------------------------------------------------ connections
    def _http(self, conn, request):
        if request.path.split("?", 1)[0] == "/healthz":
            return conn.respond(http.HTTPStatus.OK, "OK\n")
        return None

    async def _connection(self, conn) -> None:
        sid = next(self._ids)
        self.counts["connections"] += 1
        session = Session(self.policy.session(seed=self.cfg.seed + sid), self.adapter, mode=self.cfg.mode)
        log.info("client %d connected from %s", sid, conn.remote_address)
        prev_total_ms = None
        try:
            await conn.send(self._metadata_frame)
            async for frame in conn:
                t0 = time.perf_counter()
                await conn.send(await self._answer(session, frame, prev_total_ms))
                prev_total_ms = 1e3 * (time.perf_counter() - t0)
        except websockets.exceptions.ConnectionClosed as e:
            log.info("client %d: connection closed (%s)", sid, _one_line(e))
        else:
            log.info("client %d disconnected", sid)

    async def _answer(self, session: Session, frame, prev_total_ms: float | None) -> bytes | str:
        """One request frame -> the reply frame (bytes) or an error frame (str)."""
        self.counts["requests"] += 1
        try:
            msg = wire.decode(frame, max_frame_bytes=self.cfg.max_frame_bytes)
            t0 = time.perf_counter()
            reply = await self._loop.run_in_executor(self._worker, session.handle, msg)
            timing = {"infer_ms": 1e3 * (time.perf_counter() - t0)}
            if prev_total_ms is not None:
                timing["prev_total_ms"] = prev_total_ms
            reply["server_timing"] = timing
            return wire.encode(reply)
        except MintError as e:
            self.counts["errors"] += 1
            log.debug("bad request: %s", e)
            return f"error: {_one_line(e)}"
        except Exception as e:  # a bug: the client gets one line, the log the traceback
            self.counts["errors"] += 1
            log.exception("internal error")
            text = f"internal error: {type(e).__name__}: {_one_line(e)}"
            return text + "\n" + traceback.format_exc() if self.cfg.debug else text


def build_server(
    checkpoint,
    *,
    step: int | None = None,
    layout: str = "libero",
    replan_every: int = 4,
    ensemble: str = "intent",
    sampling: str | None = None,
    resize: bool = False,
    cfg: ServeConfig = ServeConfig(),
) -> PolicyServer:
    """A server for a policy checkpoint (a `mint train policy` workdir or checkpoint dir). `ensemble` and
    `sampling` (None: the default) as the released policy of its kind runs them: MINT-4B's intent ensemble and greedy
    decoding for a PaliGemma backbone, MINT-Light's (top-k 3) otherwise."""
    ens.for_policy(ensemble, "")  # an unknown name fails before the checkpoint is read
    params, tok, pcfg, scfg, assets = load_policy(checkpoint, step)
    policy = Policy(
        params,
        tok,
        pcfg,
        scfg,
        norm_stats=assets.get("norm_stats"),
        ensemble=ens.for_policy(ensemble, pcfg.backbone),
        sampling=SamplingConfig.for_policy(pcfg.backbone, sampling),
        n_action_steps=replan_every,
        seed=cfg.seed,
    )
    adapter = make_adapter(layout, ObservationSpec.of(policy), resize=resize)
    return PolicyServer(policy, adapter, cfg, source=assets.get("source"))
