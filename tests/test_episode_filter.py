"""Episode filters (`DatasetSpec.include` / `exclude`, `data/episode_filter.py`) on the LIBERO fixture, whose six
episodes keep LIBERO's source demo file in `episode_metadata/file_path` (KITCHEN_SCENE3/4/6/8, LIVING_ROOM_SCENE2,
STUDY_SCENE1): the paper's one-shot base split (LIBERO-90 without LIVING_ROOM_SCENE 1-3) is such a filter."""

import json

import numpy as np
import pytest

from mint_jax.data import Loader, open_dataset
from mint_jax.data.config import DataConfig, DatasetSpec
from mint_jax.data.dataset import canonical_episodes
from mint_jax.data.episode_filter import keep_np
from mint_jax.data.stats import compute_norm_stats
from mint_jax.errors import ConfigError
from tests.fixtures import rlds_path

LENGTHS = {"KITCHEN_SCENE8": 33, "LIVING_ROOM_SCENE2": 37, "KITCHEN_SCENE3": 33, "KITCHEN_SCENE4": 24}
LENGTHS |= {"KITCHEN_SCENE6": 31, "STUDY_SCENE1": 23}
ONE_SHOT_BASE = r"LIVING_ROOM_SCENE[123]_"


def _spec(**kw) -> DatasetSpec:
    return DatasetSpec(str(rlds_path("libero_10_no_noops")), **kw)


def _episodes(spec) -> list[tuple[str, int, str]]:
    eps = canonical_episodes(open_dataset(spec), with_images=False)
    return sorted(
        (ep["episode_id"].decode(), len(ep["actions"]), ep["language"][0].decode()) for ep in eps.as_numpy_iterator()
    )


def _loader_pass(spec, horizon=8, **kw):
    cfg = DataConfig(datasets=(spec,), horizon=horizon, batch_size=16, shuffle=False, repeat=False, **kw)
    frames = [b for b in Loader(cfg.replace(actions_only=True), process_index=0, process_count=1)]
    return sum(len(b["actions"]) for b in frames), {bytes(e) for b in frames for e in b["episode_id"]}


@pytest.mark.parametrize(
    "kw, scenes",
    [
        ({"exclude": (ONE_SHOT_BASE,)}, set(LENGTHS) - {"LIVING_ROOM_SCENE2"}),
        ({"include": ("moka",)}, {"KITCHEN_SCENE8", "KITCHEN_SCENE3"}),  # in the file name and the instruction
        ({"include": ("close it$",)}, {"KITCHEN_SCENE4", "KITCHEN_SCENE6"}),  # the instruction's end
        ({"include": ("KITCHEN",), "exclude": ("SCENE[34]_",)}, {"KITCHEN_SCENE8", "KITCHEN_SCENE6"}),
    ],
)
def test_filters_pick_the_episodes_everywhere(kw, scenes):
    """The canonical episodes, a Loader pass (every frame of the kept episodes, none of the others) and the
    statistics agree with the filter."""
    spec = _spec(**kw)
    kept = _episodes(spec)
    assert len(kept) == len(scenes)
    n, ids = _loader_pass(spec)
    assert n == sum(LENGTHS[s] for s in scenes)
    assert ids == {e.encode() for e, _, _ in kept}
    st = compute_norm_stats([open_dataset(spec)], progress=False)
    every = compute_norm_stats([open_dataset(_spec())], progress=False)
    assert not np.allclose(st.actions.mean, every.actions.mean)


def test_the_python_and_graph_filters_agree():
    """`keep_np` (Python `re`) on each episode's file path and first instruction decides as the pipeline (RE2)."""
    from mint_jax.data.rlds import read_episodes

    ds = open_dataset(_spec())
    raw = read_episodes(ds.source, ["language_instruction"], ("episode_metadata/file_path",))
    meta = {
        ep["episode_id"].decode(): (
            ep["metadata"]["episode_metadata/file_path"].decode(),
            ep["steps"]["language_instruction"][0].decode(),
        )
        for ep in raw.as_numpy_iterator()
    }
    for kw in ({"exclude": (ONE_SHOT_BASE,)}, {"include": ("soup|book",)}, {"include": ("^put",), "exclude": ("mug",)}):
        spec = _spec(**kw)
        graph = {e for e, _, _ in _episodes(spec)}
        python = {e for e, (path, lang) in meta.items() if keep_np(spec, path, lang)}
        assert graph == python and 0 < len(graph) < len(meta), kw


def test_a_filtered_out_short_episode_is_no_error():
    """H = 30 with short_episodes='error': the 24- and 23-step episodes would stop the stream, unless filtered out."""
    with pytest.raises(Exception, match="fewer than the action horizon H=30"):
        _loader_pass(_spec(), horizon=30)
    n, _ = _loader_pass(_spec(exclude=("KITCHEN_SCENE4", "STUDY_SCENE1")), horizon=30)
    assert n == 33 + 37 + 33 + 31


def test_a_bad_pattern_is_named():
    with pytest.raises(ConfigError, match=r"DatasetSpec.exclude: 'SCENE\[1' is not a regular expression"):
        _spec(exclude=("SCENE[1",))
    assert _spec(include="moka").include == ("moka",)  # one pattern as a string


def test_one_demonstration_by_its_id_listed_by_inspect(capsys):
    """`mint data inspect --episodes [REGEX]` lists ids; `include=("^ID$",)` (also through `--set`) keeps that one
    episode alone, in the canonical episodes and a Loader pass, and the Python filter agrees."""
    from mint_jax import overrides
    from mint_jax.cli import main
    from mint_jax.configs.policy import get_preset

    path = str(rlds_path("libero_10_no_noops"))
    assert main(["data", "inspect", "--dataset", path, "--episodes", "moka", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [e["steps"] for e in listed] == [33, 33] and all("moka" in e["language"] for e in listed)
    one = listed[1]["episode_id"]
    assert one.endswith("__1") and "tfrecord" in one
    cfg = overrides.apply_strings(get_preset("mint30m_dummy"), [f"data.datasets.0.include=^{one}$"])
    spec = cfg.data.datasets[0]
    assert spec.include == (f"^{one}$",)
    assert [e for e, _, _ in _episodes(spec)] == [one]
    assert _loader_pass(spec) == (33, {one.encode()})
    assert keep_np(spec, listed[1]["file_path"], listed[1]["language"], one)
    assert not keep_np(spec, listed[0]["file_path"], listed[0]["language"], listed[0]["episode_id"])
    assert main(["data", "inspect", "--dataset", path, "--episodes"]) == 0
    out = capsys.readouterr().out
    assert out.count("tfrecord") == 6 and "6 episodes; one alone: --set 'data.datasets.0.include=^ID$'" in out
