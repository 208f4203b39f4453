"""The next-scale autoregressive policy: MINT-30M (`model.py`) and MINT-4B (`mint4b.py`) share the machinery.

    config.py         PolicyConfig / ContextConfig          transformer.py  blocks, nn.scan stack, KV cache
    context.py        the context prefix (cameras, state, language)
    model.py          MintPolicy: full / prefill / cached passes    mint4b.py  PaliGemma prefix + Gemma expert
    decode.py         scale-by-scale generation in one jit  masks.py        hybrid attention masks
    sampling.py       token sampling, confidence, best-of-N ensemble.py     intent / temporal ensembling
    observation.py    checked model inputs                  api.py          Policy.load(...).infer(obs)
    injection.py      one-shot intent injection             weights.py      initial weights (fresh, openpi, MINT)
    frozen_tokenizer.py  the frozen SDAT a policy needs, checked against its token layout

Importing this package imports nothing heavy.
"""
