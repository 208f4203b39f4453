"""`hf://` paths: a Hugging Face Hub repository (or a folder in it) wherever a checkpoint or dataset path is taken.

    hf://OWNER/NAME[@REVISION][/SUB/FOLDER]            a model repository (e.g. a policy or tokenizer checkpoint)
    hf://datasets/OWNER/NAME[@REVISION][/SUB/FOLDER]   a dataset repository (e.g. an RLDS or LeRobot dataset)

    local = resolve("hf://huangrm/MINT-tokenizer-libero-130")   # -> a folder in huggingface_hub's cache
    local = resolve("runs/sdat")                                # any other path: returned as it is

Resolution goes through `huggingface_hub.snapshot_download`, so its cache and settings apply: `HF_HOME` /
`HF_HUB_CACHE` (where the cache is), `HF_HUB_OFFLINE=1` (never the network: only what is cached), `HF_TOKEN`.
A repository missing from the cache while offline (or without network) is one line naming the repository, the
revision and the cache folder. Nothing here imports huggingface_hub unless an `hf://` path is given.
"""

from __future__ import annotations

import os
import pathlib
import re

from mint_jax.errors import MintError

PREFIX = "hf://"
_SPEC = re.compile(r"^hf://(?P<datasets>datasets/)?(?P<repo>[\w.-]+/[\w.-]+)(?:@(?P<rev>[^/]+))?(?P<sub>/.*)?$")


class HubError(MintError):
    pass


def is_hub(path) -> bool:
    return isinstance(path, str) and path.startswith(PREFIX)


def parse(spec: str) -> dict:
    """{'repo_id', 'repo_type' ('model' | 'dataset'), 'revision' (None: main), 'subfolder' ('' for the root)}."""
    m = _SPEC.match(spec)
    if not m:
        raise HubError(
            f"{spec!r}: not an hf:// path (hf://OWNER/NAME[@REVISION][/FOLDER] or hf://datasets/OWNER/NAME[...])"
        )
    return {
        "repo_id": m["repo"],
        "repo_type": "dataset" if m["datasets"] else "model",
        "revision": m["rev"],
        "subfolder": (m["sub"] or "").strip("/"),
    }


def cache_dir() -> str:
    """The Hub cache, read from the environment now (huggingface_hub reads it once, at its import)."""
    if os.environ.get("HF_HUB_CACHE"):
        return os.environ["HF_HUB_CACHE"]
    home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return os.path.join(os.path.expanduser(home), "hub")


def resolve(path):
    """A local path for `path`: an `hf://` path's folder in the Hub cache (downloaded there unless offline);
    any other path unchanged."""
    if not is_hub(path):
        return path
    p = parse(path)
    try:
        from huggingface_hub import snapshot_download
        from huggingface_hub.errors import LocalEntryNotFoundError, RepositoryNotFoundError, RevisionNotFoundError
    except ImportError:
        raise HubError(f"{path}: hf:// paths need huggingface_hub (pip install huggingface_hub)") from None
    offline = os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on")
    where = cache_dir()
    try:
        root = snapshot_download(
            p["repo_id"], repo_type=p["repo_type"], revision=p["revision"], cache_dir=where, local_files_only=offline
        )
    except (LocalEntryNotFoundError, FileNotFoundError) as e:
        raise HubError(
            f"{path}: {p['repo_type']} repository {p['repo_id']} (revision {p['revision'] or 'main'}) is not in "
            f"the Hugging Face cache {where}" + (" and HF_HUB_OFFLINE is set" if offline else f" ({e})")
        ) from None
    except (RepositoryNotFoundError, RevisionNotFoundError) as e:
        raise HubError(f"{path}: {type(e).__name__}: {str(e).splitlines()[0]}") from None
    local = pathlib.Path(root) / p["subfolder"]
    if not local.exists():
        raise HubError(f"{path}: no folder {p['subfolder']!r} in {p['repo_id']} (snapshot {root})")
    return str(local)
