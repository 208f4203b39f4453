"""`hf://` paths (`mint_jax/hub.py`) through a Hugging Face cache built by hand, as huggingface_hub lays it out
(`hub/models--OWNER--NAME/refs/main` holding a commit id, `snapshots/<commit>/...`): a tokenizer checkpoint and
an RLDS dataset read from it offline; a repository or folder that is not there is one error naming it."""

import shutil

import pytest

from mint_jax import hub
from mint_jax.data.rlds import open_rlds
from mint_jax.tokenizer.checkpoint import load_tokenizer
from tests.fixtures import fixtures_root, rlds_path, untrained_tokenizer

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _snapshot(cache, kind: str, repo: str, revision: str = "main"):
    d = cache / "hub" / f"{kind}s--{repo.replace('/', '--')}"
    (d / "refs").mkdir(parents=True, exist_ok=True)
    (d / "refs" / revision).write_text(COMMIT)
    snap = d / "snapshots" / COMMIT
    snap.mkdir(parents=True, exist_ok=True)
    return snap


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return tmp_path / "hf"


def test_parse():
    assert hub.parse("hf://huangrm/MINT-tokenizer-libero-130") == {
        "repo_id": "huangrm/MINT-tokenizer-libero-130",
        "repo_type": "model",
        "revision": None,
        "subfolder": "",
    }
    assert hub.parse("hf://datasets/o/n@v1.0/libero/x") == {
        "repo_id": "o/n",
        "repo_type": "dataset",
        "revision": "v1.0",
        "subfolder": "libero/x",
    }
    assert hub.resolve("runs/sdat") == "runs/sdat"
    with pytest.raises(hub.HubError, match="not an hf:// path"):
        hub.parse("hf://just-a-name")


def test_a_tokenizer_and_a_dataset_from_the_cache(cache):
    snap = _snapshot(cache, "model", "someone/sdat")
    untrained_tokenizer(snap / "sdat", str(fixtures_root() / "rlds"))
    _, cfg, assets = load_tokenizer("hf://someone/sdat/sdat")
    assert cfg.codebook_size == 64 and "norm_stats" in assets
    data = _snapshot(cache, "dataset", "someone/libero", revision="v2")
    shutil.copytree(rlds_path("libero_10_no_noops"), data / "libero_10_no_noops")
    src = open_rlds("hf://datasets/someone/libero@v2/libero_10_no_noops")
    assert src.num_episodes == 6 and str(src.directory).startswith(str(data))


def test_what_is_not_cached_is_named(cache):
    with pytest.raises(hub.HubError, match=r"model repository nobody/nothing \(revision main\) is not in the Hugging"):
        hub.resolve("hf://nobody/nothing")
    _snapshot(cache, "model", "someone/empty")
    with pytest.raises(hub.HubError, match="no folder 'sub' in someone/empty"):
        hub.resolve("hf://someone/empty/sub")
    from mint_jax.cli import main

    assert main(["tokenizer", "encode", "--checkpoint", "hf://nobody/nothing", "--actions", "x.npy", "--out", "y"]) == 2
