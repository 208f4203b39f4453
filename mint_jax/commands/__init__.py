"""The `mint` command groups, one module each (the CLI layer: `mint_jax/cli.py` builds the parser from them).

    tokenizer.py  mint convert sdat-torch, mint tokenizer encode / decode
    convert.py    mint convert openpi
    train.py      mint train tokenizer / policy
    sim.py        mint sim ...
    eval.py       mint eval ...
Each imports its library modules when its command runs, so `mint --help` stays fast.
"""
