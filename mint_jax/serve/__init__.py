"""The policy server: openpi's websocket + msgpack-numpy protocol, so openpi's clients drive a MINT policy.

    wire.py      msgpack-numpy frames, decoded within limits (no pickle)
    adapters.py  request keys (openpi's LIBERO layout, or the project's) -> the policy's raw observation;
                 actions back in the client's dataset convention
    session.py   one connection's episode: ensembler, per-step or whole-chunk replies, reset, intent injection
    server.py    the asyncio websockets server: metadata frame, error frames, /healthz, one model thread

The command is `mint serve` (`mint_jax/commands/serve.py`).
"""
