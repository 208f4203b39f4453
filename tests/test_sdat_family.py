"""The converter is general: members of the reference model family other than the released one
(other horizons and scale lists, K = 4 with partially shared phis, L2 search, one shared phi, no
LayerNorm, no patchwise branches, identity phi, 14-D actions) convert and reproduce the outputs of
MINT's PyTorch code. Data: tests/data/sdat_family (made by its generate.py from the reference code).
"""

import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.interop import sdat_torch as st
from mint_jax.tokenizer.model import SDAT

DATA = pathlib.Path(__file__).parent / "data" / "sdat_family"
CASES = sorted(p.stem for p in DATA.glob("*.json"))


def rel(x, y) -> float:
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    assert x.shape == y.shape, (x.shape, y.shape)
    return float(np.abs(x - y).max() / max(np.abs(y).max(), 1e-30))


def test_cases_present():
    assert len(CASES) == 5, CASES


@pytest.mark.parametrize("name", CASES)
def test_family_member_converts_and_matches(name):
    cfg = st.load_reference_config(DATA / f"{name}.json")
    z = np.load(DATA / f"{name}.npz")
    sd = {k[3:]: z[k] for k in z.files if k.startswith("sd/")}
    io = {k[3:]: z[k] for k in z.files if k.startswith("io/")}
    params = st.convert_state_dict(sd, cfg)
    # conversion is lossless both ways (every tensor but the reference's usage buffer)
    back = st.params_to_torch(params, cfg)
    assert set(back) == set(sd) - set(st.IGNORED_KEYS)
    for k, v in back.items():
        np.testing.assert_array_equal(v, sd[k], err_msg=k)
    m = SDAT(cfg)
    out = jax.jit(m.apply)({"params": params}, jnp.asarray(io["inputs"]))  # one program: op by op is ~10x the time
    for k in range(cfg.num_scales):
        np.testing.assert_array_equal(np.asarray(out["idx"][k]), io[f"idx_s{k + 1}"])
        assert rel(out["xhat_k"][k], io[f"xhat_s{k + 1}"]) < 1e-5
    assert rel(out["xhat"], io["xhat"]) < 1e-5
    assert rel(out["vq_loss"], io["vq"]) < 1e-5
    tf = jax.jit(lambda p, i: m.apply({"params": p}, i, method=SDAT.teacher_forcing_inputs))(params, out["idx"])
    assert rel(tf, io["tf"]) < 1e-5
    kw = json.loads((DATA / f"{name}.json").read_text())["build_vqvae_model_kwargs"]
    assert cfg.distance == ("cosine" if kw["znorm"] else "l2")
