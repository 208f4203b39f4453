"""`mint convert mint-lerobot`: the authors' released MINT-4B (a LeRobot 0.5.1 policy) -> a MINT policy checkpoint.

The fixture (`tests/data/mint_lerobot/`, its README says how it was made) is a tiny MINT-4B built and run by the
release's own PyTorch code with random weights: its LeRobot policy folder, the tokenizer's configs, and the
inputs with the release's tokens, logits, actions, intent and teacher-forced logits. The converted model must give
the same tokens, logits and actions (1e-4 relative, float32).
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax import cli
from mint_jax.hub import HubError
from mint_jax.interop import mint_lerobot
from mint_jax.interop.sdat_torch import ConversionError
from mint_jax.policy.api import Policy, load_policy
from mint_jax.policy.decode import GREEDY, generate_fn
from mint_jax.tokenizer.model import SDAT

DATA = pathlib.Path(__file__).parent / "data" / "mint_lerobot"
POLICY, TOKENIZER = DATA / "policy", DATA / "tokenizer"


@pytest.fixture(scope="module")
def ref():
    with np.load(DATA / "reference.npz") as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    from mint_jax.policy.weights import convert_mint_lerobot

    out = tmp_path_factory.mktemp("mint_lerobot") / "ckpt"
    report = convert_mint_lerobot(POLICY, out, tokenizer=TOKENIZER)
    return out, report


def _obs(ref):
    return {
        "images": {"primary": ref["images_primary"], "wrist": ref["images_wrist"]},
        "image_masks": {"primary": ref["image_masks_primary"], "wrist": ref["image_masks_wrist"]},
        "text_ids": ref["text_ids"],
        "text_mask": ref["text_mask"],
    }


def _rel_err(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / max(np.abs(np.asarray(b)).max(), 1e-12))


@pytest.fixture(scope="module")
def loaded(converted):
    params, tok, pcfg, scfg, assets = load_policy(converted[0])
    return Policy(params, tok, pcfg, scfg, norm_stats=assets["norm_stats"], sampling=GREEDY)


def test_parity_with_the_release(loaded, ref):
    """Greedy KV-cached decoding: the release's tokens exactly, its logits and continuous actions within 1e-4
    relative; the gripper the release decodes as -1 (open) / +1 (closed) is mint's 1 / 0; intent E[idx_1]."""
    gen = generate_fn(loaded.model, loaded.sdat, GREEDY)
    out = jax.device_get(gen(loaded.params, jax.tree.map(jnp.asarray, _obs(ref)), jax.random.PRNGKey(0)))
    for k in range(len(loaded.cfg.scales)):
        np.testing.assert_array_equal(out["idx"][k], ref[f"idx_s{k + 1}"])
        assert _rel_err(out["logits"][k], ref[f"logits_s{k + 1}"]) < 1e-4
    assert len({int(i) for k in range(3) for i in np.ravel(ref[f"idx_s{k + 1}"])}) > 4  # the tokens depend on inputs
    assert _rel_err(out["actions"][..., :6], ref["actions"][..., :6]) < 1e-4
    np.testing.assert_array_equal(out["actions"][..., 6], (1.0 - ref["actions"][..., 6]) / 2.0)
    np.testing.assert_allclose(out["intent"], ref["intent"], rtol=1e-5, atol=1e-6)


def test_teacher_forced_pass_matches_the_release(loaded, ref):
    """The training path: the SDAT's tokens of given actions (the release's -1/+1 gripper fed as mint's canonical
    (1 - g) / 2) and the joint prefix + suffix pass's logits."""
    sdat, model = loaded.sdat, loaded.model
    a = ref["train_actions"].copy()
    a[..., 6] = (1.0 - a[..., 6]) / 2.0

    @jax.jit
    def teacher_forced(params, obs, actions):
        idx = sdat.apply({"params": params["tokenizer"]}, actions, method=SDAT.encode)
        tf_in = sdat.apply({"params": params["tokenizer"]}, idx, method=SDAT.teacher_forcing_inputs)
        return idx, model.apply({"params": params["policy"]}, obs, tf_in)[0]

    idx, logits = teacher_forced(loaded.params, jax.tree.map(jnp.asarray, _obs(ref)), jnp.asarray(a))
    np.testing.assert_array_equal(np.concatenate([np.asarray(i) for i in idx], axis=1), ref["train_tokens"])
    assert _rel_err(logits, ref["train_logits"]) < 1e-4


def test_checkpoint_records_the_conventions(converted):
    out, report = converted
    _, _, pcfg, scfg, assets = load_policy(out, params=False)
    assert (pcfg.backbone, pcfg.paligemma, pcfg.intent, pcfg.start_token) == (
        "paligemma",
        "dummy",
        "codebook",
        "learned",
    )
    assert pcfg.context.cameras == ("primary", "wrist") and pcfg.context.state_dim == 32
    assert pcfg.context.max_text_len == 24 and pcfg.context.prompt_format == "pi05"
    assert tuple(scfg.scales) == (1, 2, 4) and scfg.layout.gripper_values == (0.0, 1.0)
    src = assets["source"]
    assert src["cameras"] == {"observation.images.image": "primary", "observation.images.image2": "wrist"}
    assert src["gripper"] == "canonical" and src["action_norm_mode"] == "none"
    ns = assets["norm_stats"]
    assert ns["normalization"] == "quantile" and ns["clip_normalized"] is False
    assert len(ns["norm_stats"]["state"]["q01"]) == 8 and len(ns["norm_stats"]["actions"]["q99"]) == 7
    assert report["params"] == sum(int(np.size(x)) for x in jax.tree.leaves(load_policy(out)[0]))


def test_cli_convert_then_serve_style_inference(tmp_path, capsys):
    """`mint convert mint-lerobot` end to end, then the checkpoint loaded as `mint serve` loads it (`Policy.load`)
    and one control step from a raw observation (uint8 images, raw state, a prompt)."""
    out = tmp_path / "ckpt"
    # byte prompts (the tiny model has no SentencePiece model): the pi05 prompt with 32 state bins is ~180 bytes
    argv = ["convert", "mint-lerobot", "--checkpoint", str(POLICY), "--tokenizer", str(TOKENIZER)]
    argv += ["--out", str(out), "--max-text-len", "192"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed and "observation.images.image -> primary" in printed
    assert cli.main(argv) != 0 and "--overwrite" in capsys.readouterr().err  # an existing checkpoint stays
    policy = Policy.load(out, sampling=GREEDY)
    assert policy.cfg.context.max_text_len == 192
    rng = np.random.default_rng(0)
    raw = {
        "images": {c: rng.integers(0, 256, (224, 224, 3), dtype=np.uint8) for c in ("primary", "wrist")},
        "state": rng.standard_normal(8).astype(np.float32),
        "prompt": "put the bowl on the plate",
    }
    action = policy.infer(raw)
    assert action.shape == (7,) and np.all(np.isfinite(action)) and action[6] in (0.0, 1.0)
    # `mint serve` runs it as the release does: greedy decoding, MINT-4B's intent ensemble (T = 0.1, no confidence)
    from mint_jax.policy.ensemble import EnsembleConfig
    from mint_jax.serve.server import build_server

    served = build_server(out, layout="generic").policy
    assert served.sampling.method == "greedy" and served.ensemble_cfg == EnsembleConfig.mint4b()
    assert build_server(out, layout="generic", sampling="top_k").policy.sampling.method == "top_k"


# ------------------------------------------------------------------------------ bad input
def _copy_release(tmp_path) -> pathlib.Path:
    d = tmp_path / "policy"
    shutil.copytree(POLICY, d)
    return d


def test_pickle_refused_without_the_flag(tmp_path):
    d = _copy_release(tmp_path)
    (d / "model.safetensors").unlink()
    (d / "pytorch_model.pth").write_bytes(b"not read")
    with pytest.raises(ConversionError, match="--allow-pickle"):
        mint_lerobot.read_release(d, tokenizer=TOKENIZER)


def _rewrite_weights(d: pathlib.Path, edit):
    from safetensors.numpy import save_file

    sd = {k: np.ascontiguousarray(v) for k, v in mint_lerobot.read_safetensors(d / "model.safetensors").items()}
    edit(sd)
    save_file(sd, str(d / "model.safetensors"))


def test_renamed_key_is_named(tmp_path):
    from mint_jax.policy.weights import convert_mint_lerobot

    d = _copy_release(tmp_path)
    old = "model.paligemma_with_expert.gemma_expert.model.layers.2.self_attn.o_proj.weight"
    _rewrite_weights(d, lambda sd: sd.__setitem__(old.replace("o_proj", "out_proj"), sd.pop(old)))
    with pytest.raises(ConversionError) as e:
        convert_mint_lerobot(d, tmp_path / "out", tokenizer=TOKENIZER)
    msg = str(e.value)
    assert old[len("model.") :] in msg and "out_proj" in msg and "(64, 128)" in msg
    assert not (tmp_path / "out").exists()


def test_mis_shaped_leaf_lists_path_and_shapes(tmp_path):
    from mint_jax.policy.weights import convert_mint_lerobot

    d = _copy_release(tmp_path)
    _rewrite_weights(d, lambda sd: sd.__setitem__("model.level_embs.weight", np.zeros((4, 64), np.float32)))
    with pytest.raises(ConversionError, match=r"level_embedding: from the release \(4, 64\), mint_jax needs \(3, 64\)"):
        convert_mint_lerobot(d, tmp_path / "out", tokenizer=TOKENIZER)


def test_missing_tokenizer_config_says_what_is_needed(tmp_path):
    with pytest.raises(ConversionError, match="patch_nums.*--tokenizer"):
        mint_lerobot.read_release(POLICY)


def test_mint_light_is_refused_with_what_mint_lacks(tmp_path):
    d = _copy_release(tmp_path)
    conf = json.loads((d / "config.json").read_text())
    (d / "config.json").write_text(json.dumps({**conf, "type": "mint_light"}))
    with pytest.raises(ConversionError, match="MINT-Light.*DINOv3.*SigLIP2"):
        mint_lerobot.read_release(d, tokenizer=TOKENIZER)


def test_unknown_hf_repo_offline_is_not_in_the_cache(tmp_path, monkeypatch):
    pytest.importorskip("huggingface_hub")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(HubError, match="huangrm/MINT-libero-130.*not in the Hugging Face cache"):
        mint_lerobot.read_release("hf://huangrm/MINT-libero-130", tokenizer=TOKENIZER)


def test_hf_path_reads_a_cached_release(tmp_path, monkeypatch):
    """The release as a Hub repository in a cache built by hand (huggingface_hub's layout)."""
    pytest.importorskip("huggingface_hub")
    cache = tmp_path / "hub"
    snap = cache / "models--huangrm--MINT-libero-130" / "snapshots" / ("a" * 40)
    shutil.copytree(POLICY, snap)
    (snap.parents[1] / "refs").mkdir()
    (snap.parents[1] / "refs" / "main").write_text("a" * 40)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setitem(os.environ, "HF_HUB_OFFLINE", "1")
    rel = mint_lerobot.read_release("hf://huangrm/MINT-libero-130", tokenizer=TOKENIZER)
    assert rel.config["type"] == "mint" and "paligemma_with_expert.gemma_expert.model.norm.weight" in rel.state_dict
