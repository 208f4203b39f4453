"""Next-scale autoregressive policy pieces: attention masks, token sampling, intent-based ensembling.

`masks` builds the hybrid context/scale attention masks (level form and openpi cumsum form),
`sampling` draws codebook tokens and scores chunks by confidence, `ensemble` blends overlapping
action chunks with a fixed-size ring buffer. Importing this package imports nothing heavy.
"""
