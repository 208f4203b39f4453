"""`mint convert sdat-torch`, `mint tokenizer encode|decode`, and their bad-input errors."""

import numpy as np
import pytest

from mint_jax.cli import main
from tests.fixtures import REPO_ROOT, fixture_path


@pytest.fixture(scope="module")
def ref_files():
    d = fixture_path("sdat_reference")
    return d / "released_state_dict.npz", d / "released_config.json", dict(np.load(d / "released_io.npz"))


@pytest.fixture(scope="module")
def ckpt(ref_files, tmp_path_factory):
    sd, cfg, _ = ref_files
    out = tmp_path_factory.mktemp("ck") / "sdat"
    argv = ["convert", "sdat-torch", "--state-dict", str(sd), "--config", str(cfg), "--gripper", "release"]
    assert main([*argv, "--out", str(out)]) == 0
    return out


def _err(capsys):
    return capsys.readouterr().err


def test_convert_encode_decode_round_trip(ckpt, ref_files, tmp_path):
    _, _, io = ref_files
    acts = tmp_path / "a.npy"
    np.save(acts, io["inputs"])
    assert (
        main(
            [
                "tokenizer",
                "encode",
                "--checkpoint",
                str(ckpt),
                "--actions",
                str(acts),
                "--out",
                str(tmp_path / "t.npz"),
                "--batch-size",
                "10",
            ]
        )
        == 0
    )
    tok = np.load(tmp_path / "t.npz")
    for k in (1, 2, 3):
        assert tok[f"idx_s{k}"].dtype == np.int32
        np.testing.assert_array_equal(tok[f"idx_s{k}"], io[f"idx_s{k}"])
    assert (
        main(
            [
                "tokenizer",
                "decode",
                "--checkpoint",
                str(ckpt),
                "--tokens",
                str(tmp_path / "t.npz"),
                "--out",
                str(tmp_path / "d.npz"),
            ]
        )
        == 0
    )
    dec = np.load(tmp_path / "d.npz")
    np.testing.assert_allclose(dec["actions"], io["action_from_idx"], rtol=0, atol=1e-5)
    assert set(np.unique(dec["actions"][..., 6])) <= {-1.0, 1.0}
    for k in (1, 2, 3):
        np.testing.assert_allclose(dec[f"xhat_s{k}"], io[f"xhat_s{k}"][..., :6], rtol=0, atol=1e-5)


@pytest.mark.parametrize("shape,needle", [((4, 16, 6), "(B, 16, 7)"), ((4, 8, 7), "horizon 16")])
def test_wrong_action_shape(ckpt, tmp_path, capsys, shape, needle):
    np.save(tmp_path / "a.npy", np.zeros(shape, np.float32))
    out = tmp_path / "t.npz"
    assert (
        main(
            ["tokenizer", "encode", "--checkpoint", str(ckpt), "--actions", str(tmp_path / "a.npy"), "--out", str(out)]
        )
        == 2
    )
    err = _err(capsys)
    assert needle in err and str(shape) in err and "Traceback" not in err
    assert not out.exists()


def test_nan_actions(ckpt, tmp_path, capsys):
    a = np.zeros((3, 16, 7), np.float32)
    a[1, 5, 2] = np.nan
    np.save(tmp_path / "a.npy", a)
    assert (
        main(
            [
                "tokenizer",
                "encode",
                "--checkpoint",
                str(ckpt),
                "--actions",
                str(tmp_path / "a.npy"),
                "--out",
                str(tmp_path / "t.npz"),
            ]
        )
        == 2
    )
    err = _err(capsys)
    assert "non-finite" in err and "chunk 1, step 5, dim 2" in err
    assert not (tmp_path / "t.npz").exists()


def test_bad_tokens(ckpt, tmp_path, capsys):
    np.savez(tmp_path / "t.npz", idx_s1=np.zeros((2, 1), np.int32), idx_s2=np.zeros((2, 2), np.int32))
    assert (
        main(
            [
                "tokenizer",
                "decode",
                "--checkpoint",
                str(ckpt),
                "--tokens",
                str(tmp_path / "t.npz"),
                "--out",
                str(tmp_path / "d.npz"),
            ]
        )
        == 2
    )
    assert "idx_s3" in _err(capsys)
    np.savez(
        tmp_path / "t.npz",
        idx_s1=np.zeros((2, 1), np.int32),
        idx_s2=np.zeros((2, 2), np.int32),
        idx_s3=np.full((2, 4), 600, np.int32),
    )
    assert (
        main(
            [
                "tokenizer",
                "decode",
                "--checkpoint",
                str(ckpt),
                "--tokens",
                str(tmp_path / "t.npz"),
                "--out",
                str(tmp_path / "d.npz"),
            ]
        )
        == 2
    )
    assert "outside [0, 512)" in _err(capsys)
    assert not (tmp_path / "d.npz").exists()


def _convert(sd: dict, cfg, tmp_path, *extra):
    p = tmp_path / "sd.npz"
    np.savez(p, **sd)
    out = tmp_path / "out"
    rc = main(["convert", "sdat-torch", "--state-dict", str(p), "--config", str(cfg), "--out", str(out), *extra])
    return rc, out


def test_state_dict_missing_and_misshaped_keys(ref_files, tmp_path, capsys):
    sd_path, cfg, _ = ref_files
    sd = dict(np.load(sd_path))
    missing = dict(sd)
    del missing["decoder.up.1.block.2.conv1.weight"]
    rc, out = _convert(missing, cfg, tmp_path)
    err = _err(capsys)
    assert rc == 2 and "missing" in err and "decoder.up.1.block.2.conv1.weight" in err
    assert not out.exists()
    bad = dict(sd)
    bad["quant_conv.weight"] = np.zeros((32, 32, 5), np.float32)
    rc, out = _convert(bad, cfg, tmp_path)
    err = _err(capsys)
    assert rc == 2 and "quant_conv.weight" in err and "(32, 32, 5)" in err
    assert not out.exists()
    extra = dict(sd, **{"encoder.extra.weight": np.zeros(3, np.float32)})
    rc, _ = _convert(extra, cfg, tmp_path)
    assert rc == 2 and "encoder.extra.weight" in _err(capsys)


def test_pickle_needs_flag_and_existing_output_needs_overwrite(ref_files, ckpt, tmp_path, capsys):
    sd, cfg, _ = ref_files
    pth = tmp_path / "m.pth"
    pth.write_bytes(b"not really a pickle")
    assert (
        main(["convert", "sdat-torch", "--state-dict", str(pth), "--config", str(cfg), "--out", str(tmp_path / "o")])
        == 2
    )
    assert "--allow-pickle" in _err(capsys)
    assert main(["convert", "sdat-torch", "--state-dict", str(sd), "--config", str(cfg), "--out", str(ckpt)]) == 2
    assert "--overwrite" in _err(capsys)
    assert (
        main(
            ["convert", "sdat-torch", "--state-dict", str(sd), "--config", str(cfg), "--out", str(ckpt), "--overwrite"]
        )
        == 0
    )


def test_missing_checkpoint(tmp_path, capsys):
    np.save(tmp_path / "a.npy", np.zeros((1, 16, 7), np.float32))
    assert (
        main(
            [
                "tokenizer",
                "encode",
                "--checkpoint",
                str(tmp_path / "nope"),
                "--actions",
                str(tmp_path / "a.npy"),
                "--out",
                str(tmp_path / "t.npz"),
            ]
        )
        == 2
    )
    assert "no such checkpoint directory" in _err(capsys)


def test_safetensors_state_dict(ref_files, tmp_path):
    from safetensors.numpy import save_file

    sd_path, cfg, io = ref_files
    sd = {k: np.ascontiguousarray(v) for k, v in np.load(sd_path).items()}
    save_file(sd, str(tmp_path / "sd.safetensors"))
    out = tmp_path / "ck"
    assert (
        main(
            [
                "convert",
                "sdat-torch",
                "--state-dict",
                str(tmp_path / "sd.safetensors"),
                "--config",
                str(cfg),
                "--gripper",
                "release",  # the inputs below are the release's (-1 / +1 gripper)
                "--out",
                str(out),
            ]
        )
        == 0
    )
    from mint_jax.tokenizer.api import Tokenizer

    idx = Tokenizer.load(out).encode(io["inputs"][:4])
    np.testing.assert_array_equal(np.asarray(idx[2]), io["idx_s3"][:4])


# ------------------------------------------------------------------ the release's folder, as published
def _release_folder(ref_files, root, *, weights="model.safetensors"):
    """A tokenizer folder laid out as the release's loader reads it: its flat hydra `config.yaml` (the model's
    arguments beside training settings) and the weights as `model.safetensors`, keys under the trainer's
    `model.multi_scale_vqvae.` prefix."""
    import json

    import yaml
    from safetensors.numpy import save_file

    sd_path, cfg_path, _ = ref_files
    kwargs = json.loads(cfg_path.read_text())["build_vqvae_model_kwargs"]
    root.mkdir(parents=True)
    config = {"exp_name": "SDAT_training", "horizon": 16, "batch_size": 256, "action_norm_mode": "none", "lr": 3e-4}
    config |= {k: v for k, v in kwargs.items() if k != "codebook_reset"}
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    sd = {f"model.multi_scale_vqvae.{k}": v for k, v in np.load(sd_path).items()}
    if weights:
        save_file(sd, str(root / weights))
    return root


def _encode_decode(ckpt, actions, tmp_path):
    from mint_jax.tokenizer.api import Tokenizer

    tok = Tokenizer.load(ckpt)
    idx = [np.asarray(i) for i in tok.encode(actions)]
    return tok, idx, np.asarray(tok.decode(idx))


def test_the_released_folder_converts_as_it_is_with_the_gripper_mapped(ref_files, tmp_path, capsys, monkeypatch):
    """`--checkpoint FOLDER` (and `hf://` of it): the release's tokens exactly; `--gripper canonical` (the default)
    reads mint's gripper (1 = open) and gives the release's tokens for the same motion, and decodes to mint's
    gripper; `--gripper release` keeps -1 / +1."""
    _, _, io = ref_files
    folder = _release_folder(ref_files, tmp_path / "MINT-tokenizer-libero")
    out = {}
    for mode in ("canonical", "release"):
        out[mode] = tmp_path / mode
        assert (
            main(["convert", "sdat-torch", "--checkpoint", str(folder), "--gripper", mode, "--out", str(out[mode])])
            == 0
        )
    printed = capsys.readouterr().out
    assert "canonical gripper (1 = open, 0 = closed" in printed and "saw raw (unnormalised) actions" in printed
    raw = io["inputs"]  # the release's convention: gripper -1 = open, +1 = close
    canonical = raw.copy()
    canonical[..., 6] = (1.0 - raw[..., 6]) / 2.0  # mint's: 1 = open, 0 = closed
    tok, idx, dec = _encode_decode(out["release"], raw, tmp_path)
    for k in range(3):
        np.testing.assert_array_equal(idx[k], io[f"idx_s{k + 1}"])
    np.testing.assert_array_equal(dec[..., 6], io["action_from_idx"][..., 6])
    assert tok.assets["source"]["gripper"] == "release" and tok.assets["source"]["action_norm_mode"] == "none"
    tok, idx, dec = _encode_decode(out["canonical"], canonical, tmp_path)
    for k in range(3):
        np.testing.assert_array_equal(idx[k], io[f"idx_s{k + 1}"])  # the same tokens for the same motion
    np.testing.assert_array_equal(dec[..., 6], (1.0 - io["action_from_idx"][..., 6]) / 2.0)
    np.testing.assert_allclose(dec[..., :6], io["action_from_idx"][..., :6], rtol=1e-4, atol=1e-5)
    assert tok.cfg.layout.gripper_values == (0.0, 1.0) and tok.cfg.layout.gripper_threshold == 0.5

    # the same folder from a Hugging Face cache built by hand (huggingface_hub's layout), offline
    snap = tmp_path / "hf" / "hub" / "models--huangrm--MINT-tokenizer-libero"
    (snap / "refs").mkdir(parents=True)
    (snap / "refs" / "main").write_text("0" * 40)
    import shutil

    shutil.copytree(folder, snap / "snapshots" / ("0" * 40))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    argv = ["convert", "sdat-torch", "--checkpoint", "hf://huangrm/MINT-tokenizer-libero", "--out", str(tmp_path / "h")]
    assert main(argv) == 0
    _, idx, _ = _encode_decode(tmp_path / "h", canonical, tmp_path)
    np.testing.assert_array_equal(idx[0], io["idx_s1"])


def test_a_released_folder_without_weights_or_with_a_pickle(ref_files, tmp_path, capsys):
    folder = _release_folder(ref_files, tmp_path / "rel", weights=None)
    assert main(["convert", "sdat-torch", "--checkpoint", str(folder), "--out", str(tmp_path / "o")]) == 2
    assert "no weights (model.safetensors, *.safetensors or *.pth) in the folder" in _err(capsys)
    (folder / "ar_ckpt_best.pth").write_bytes(b"not read")
    assert main(["convert", "sdat-torch", "--checkpoint", str(folder), "--out", str(tmp_path / "o")]) == 2
    err = _err(capsys)
    assert "ar_ckpt_best.pth: torch pickle files can run arbitrary code" in err and "--allow-pickle" in err
    assert not (tmp_path / "o").exists()
    (folder / "config.yaml").write_text("horizon: 16\nlr: 0.1\n")
    assert main(["convert", "sdat-torch", "--checkpoint", str(folder), "--out", str(tmp_path / "o")]) == 2
    assert "no 'codebook_size': not an SDAT config" in _err(capsys)


def test_the_runtime_tokenizer_folder_converts_too(tmp_path):
    """The layout the release's trainer writes into a tokenizer folder and its policy reads (`config.yaml` with
    `horizon`, `model_cfg`, `quant_cfg`; `train_config.yaml` beside it), here the tiny one the release's own code
    wrote for tests/data/mint_lerobot: read as such, every weight carried over exactly."""
    from safetensors.numpy import load_file

    from mint_jax.interop import sdat_torch as st
    from mint_jax.tokenizer.api import Tokenizer

    src = REPO_ROOT / "tests" / "data" / "mint_lerobot" / "tokenizer"
    out = tmp_path / "tok"
    assert main(["convert", "sdat-torch", "--checkpoint", str(src), "--gripper", "release", "--out", str(out)]) == 0
    tok = Tokenizer.load(out)
    assert tok.cfg.scales == (1, 2, 4) and (tok.cfg.codebook_size, tok.cfg.code_dim, tok.cfg.horizon) == (64, 8, 8)
    assert tok.assets["source"]["action_norm_mode"] == "none"  # from train_config.yaml beside it
    want, got = load_file(str(src / "model.safetensors")), st.params_to_torch(tok.params, tok.cfg)
    assert set(want) - set(got) == {"quantizer.ema_vocab_hit_SV"} and set(got) <= set(want)  # a training buffer
    for k in got:
        np.testing.assert_array_equal(np.asarray(got[k]), want[k], err_msg=k)
