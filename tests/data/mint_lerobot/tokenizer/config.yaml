horizon: 8
patch_size: 1
model_cfg:
  codebook_size: 64
  codebook_dim: 8
  ch: 24
  ch_mult:
  - 1
  - 2
  action_dim: 7
  dropout: 0.0
  patchwise:
    enable: true
    d_embed: 8
    grouped_depth: 2
    norm: layer
quant_cfg:
  beta: 0.25
  znorm: true
  quant_conv_ks: 3
  quant_resi: 0.5
  share_quant_resi: 0
  patch_nums:
  - 1
  - 2
  - 4
  vae_init: -0.1
  vocab_init: -1
  codebook_reset: null
