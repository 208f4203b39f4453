"""`mint serve`: a policy checkpoint behind an openpi-compatible websocket server (`mint_jax/serve/`).

    mint serve --checkpoint DIR [--host 127.0.0.1] [--port 8000] [--layout libero|generic]
               [--replan-every K] [--mode chunk|step] [--ensemble intent|temporal|action|none]
               [--sampling greedy|top_k|...] [--resize] [--max-frame-mb 16] [--step N] [--seed S]
               [--no-warmup] [--debug]

Prints one line when it listens (the port, also for `--port 0`), then serves until SIGTERM (exit 0) or
Ctrl-C (exit 130). A bad checkpoint or option is one `mint: error: ...` line before anything listens.
"""

from __future__ import annotations

import logging
import signal
import sys

from mint_jax.errors import EXIT_INTERRUPTED, EXIT_OK
from mint_jax.policy import ensemble as ens


def cmd_serve(args) -> int:
    from mint_jax.serve.server import ServeConfig, build_server

    logging.basicConfig(level=logging.DEBUG if args.debug else logging.INFO, format="mint serve: %(message)s")
    logging.getLogger("websockets").setLevel(logging.WARNING)
    cfg = ServeConfig(
        host=args.host,
        port=args.port,
        mode=args.mode,
        max_frame_bytes=int(args.max_frame_mb * (1 << 20)),
        debug=args.debug,
        seed=args.seed,
        warmup=not args.no_warmup,
    )
    server = build_server(
        args.checkpoint,
        step=args.step,
        layout=args.layout,
        replan_every=args.replan_every,
        ensemble=args.ensemble,
        sampling=args.sampling,
        resize=args.resize,
        cfg=cfg,
    )
    m = server.metadata

    def ready(port: int) -> None:
        print(
            f"mint: serving {m['policy']} (step {m['checkpoint_step']}) on ws://{args.host}:{port} "
            f"(layout {m['layout']}, mode {m['mode']}, {m['n_action_steps']} of {m['horizon']} actions per "
            f"chunk); GET /healthz; Ctrl-C stops",
            flush=True,
        )

    sig = server.run(ready)
    print("mint: server stopped", file=sys.stderr)
    return EXIT_INTERRUPTED if sig == signal.SIGINT else EXIT_OK


def register(sub) -> None:
    p = sub.add_parser("serve", help="serve a policy checkpoint to openpi clients (websocket + msgpack)")
    p.add_argument("--checkpoint", required=True, help="policy checkpoint dir or training workdir")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: the latest)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free one; default 8000)")
    p.add_argument(
        "--layout",
        default="libero",
        choices=("libero", "generic"),
        help="request keys: openpi's LIBERO client (observation/image, observation/wrist_image, "
        "observation/state, prompt) or the project's (images, state, prompt)",
    )
    p.add_argument("--replan-every", type=int, default=4, metavar="K", help="actions executed per chunk (default 4)")
    p.add_argument(
        "--mode",
        default="chunk",
        choices=("chunk", "step"),
        help="a connection's default: chunk = every request plans and gets the (H, 7) chunk (openpi), "
        "step = one action per request, a new chunk every K",
    )
    p.add_argument(
        "--ensemble",
        default="intent",
        choices=ens.MODES,
        help="intent (default: MINT-4B's for a PaliGemma policy, MINT-Light's otherwise) | temporal | none",
    )
    p.add_argument(
        "--sampling",
        default=None,
        help="greedy | top_k | top_p | temperature (default: greedy for a PaliGemma policy, as released; else top_k 3)",
    )
    p.add_argument("--resize", action="store_true", help="resize images of another size (default: an error)")
    p.add_argument("--max-frame-mb", type=float, default=16.0, help="largest request frame (MiB; default 16)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed of the first connection (+1 per connection)")
    p.add_argument("--no-warmup", action="store_true", help="compile on the first request instead of at start")
    p.add_argument("--debug", action="store_true", help="tracebacks of internal errors in the error frames")
    p.set_defaults(func=cmd_serve)
