"""The next-scale autoregressive policy: MINT-30M (`model.py`) and MINT-4B (`mint4b.py`) share the machinery.

    config.py       PolicyConfig / ContextConfig              transformer.py  blocks, nn.scan stack, KV cache
    context.py      context prefix (cameras, state, language)  model.py        MintPolicy: full / prefill / cached passes
    decode.py       scale-by-scale generation in one jit       masks.py        hybrid attention masks
    sampling.py     token sampling, confidence, best-of-N      ensemble.py     intent / temporal ensembling
    observation.py  checked model inputs                       api.py          Policy.load(...).infer(obs)
    injection.py    one-shot intent injection                  mint4b.py       PaliGemma prefix + Gemma action expert

Importing this package imports nothing heavy.
"""
