"""Regenerates tests/data/sdat_family/*: outputs of MINT's released PyTorch SDAT for several
configurations of its model family (used by tests/test_sdat_family.py).

Needs torch and a checkout of github.com/RenMing-Huang/MINT (commit c7006c7) whose `SDAT/model`
package is importable (with its unused `torchvision` import removed):

    python tests/data/sdat_family/generate.py /path/to/checkout OUTDIR
"""

import json
import pathlib
import sys

import numpy as np
import torch

sys.path.insert(0, sys.argv[1])
OUT = pathlib.Path(sys.argv[2])
from SDAT.model import build_vqvae_model  # noqa: E402

torch.set_num_threads(2)
CONFIGS = {
    "small_released_like": (
        dict(
            codebook_size=64,
            codebook_dim=8,
            ch=24,
            ch_mult=[1, 2, 2],
            action_dim=7,
            dropout=0.1,
            patchwise={"enable": True, "d_embed": 8, "grouped_depth": 2, "norm": "layer"},
            beta=0.25,
            znorm=True,
            quant_conv_ks=3,
            quant_resi=0.5,
            share_quant_resi=0,
            patch_nums=[1, 2, 4],
            vae_init=-0.1,
            vocab_init=-1,
        ),
        16,
    ),
    "h32_k4_partial": (
        dict(
            codebook_size=64,
            codebook_dim=8,
            ch=24,
            ch_mult=[1, 1, 2, 2],
            action_dim=7,
            dropout=0.0,
            patchwise={"enable": True, "d_embed": 8, "grouped_depth": 2, "norm": "layer"},
            beta=0.25,
            znorm=True,
            quant_conv_ks=3,
            quant_resi=0.5,
            share_quant_resi=4,
            patch_nums=[1, 2, 3, 4],
            vae_init=-0.5,
            vocab_init=-1,
        ),
        32,
    ),
    "l2_shared_nonorm": (
        dict(
            codebook_size=64,
            codebook_dim=8,
            ch=24,
            ch_mult=[1, 2, 2],
            action_dim=7,
            dropout=0.0,
            patchwise={"enable": True, "d_embed": 6, "grouped_depth": 1, "norm": "none"},
            beta=0.25,
            znorm=False,
            quant_conv_ks=1,
            quant_resi=0.3,
            share_quant_resi=1,
            patch_nums=[1, 2, 4],
            vae_init=-0.5,
            vocab_init=-1,
        ),
        16,
    ),
    "plain_two_phis": (
        dict(
            codebook_size=64,
            codebook_dim=8,
            ch=16,
            ch_mult=[1, 2, 2],
            action_dim=7,
            dropout=0.0,
            patchwise={"enable": False},
            beta=0.25,
            znorm=True,
            quant_conv_ks=3,
            quant_resi=0.5,
            share_quant_resi=0,
            default_qresi_counts=2,
            patch_nums=[1, 2, 4],
            vae_init=-0.5,
            vocab_init=-1,
        ),
        16,
    ),
    "plain_identity_phi_14d": (
        dict(
            codebook_size=64,
            codebook_dim=8,
            ch=16,
            ch_mult=[1, 2],
            action_dim=14,
            dropout=0.0,
            patchwise={"enable": False},
            beta=0.25,
            znorm=True,
            quant_conv_ks=3,
            quant_resi=0.0,
            share_quant_resi=0,
            patch_nums=[1, 2, 4, 8],
            vae_init=-0.5,
            vocab_init=-1,
        ),
        16,
    ),
}
for name, (kw, H) in CONFIGS.items():
    torch.manual_seed(0)
    m = build_vqvae_model(torch.device("cpu"), **kw).eval()
    # the reference inits the codebook tiny; spread it so nearest-code choices are not near-ties
    with torch.no_grad():
        m.quantizer.embedding.weight.normal_(0, 0.5)
    rng = np.random.default_rng(0)
    D = kw["action_dim"]
    B = 8
    a = rng.uniform(-1, 1, size=(B, H, D)).astype(np.float32)
    a = np.cumsum(a, axis=1) / np.sqrt(np.arange(1, H + 1))[None, :, None]
    if kw["patchwise"]["enable"]:
        a[..., 6] = np.where(rng.uniform(size=(B, H)) > 0.5, 1.0, -1.0)
    x = torch.from_numpy(a.astype(np.float32))
    with torch.no_grad():
        rec, _, vq, parts = m(x, ret_ms_l1=True)
        idx = m.inp_to_idxBl(x)
        tf = m.quantizer.idxBl_to_next_scale_input(idx)
    sd = {k: v.numpy() for k, v in m.state_dict().items()}
    out = {"inputs": a, "xhat": rec.numpy(), "vq": np.float32(vq.item()), "tf": tf.numpy()}
    for k, (p, i) in enumerate(zip(parts, idx)):
        out[f"xhat_s{k + 1}"] = p.numpy()
        out[f"idx_s{k + 1}"] = i.numpy().astype(np.int32)
    np.savez_compressed(
        OUT / f"{name}.npz", **{"sd/" + k: v for k, v in sd.items()}, **{"io/" + k: v for k, v in out.items()}
    )
    json.dump({"build_vqvae_model_kwargs": kw, "horizon": H}, open(OUT / f"{name}.json", "w"))
    print(name, len(sd), "keys", [tuple(i.shape) for i in idx])
