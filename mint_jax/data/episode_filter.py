"""Episode filters of a dataset (`DatasetSpec.include` / `exclude`): which episodes of an RLDS dataset a run reads.

    DatasetSpec(".../libero_90_no_noops", exclude=(r"LIVING_ROOM_SCENE[123]_",))   # the paper's one-shot base set
    DatasetSpec(".../libero_90_no_noops", include=(r"KITCHEN_SCENE3_turn_on_the_stove",))
    DatasetSpec(".../libero_90_no_noops", include=(r"^liber_o90-train.tfrecord-00003-of-00016__7$",))  # one demo

A pattern is a regular expression (RE2 syntax, as `tf.strings.regex_full_match`; searched, not anchored) in the
episode's *key*: its `episode_metadata/file_path` (LIBERO's RLDS keeps the source demo file there, e.g.
`.../libero_90/LIVING_ROOM_SCENE1_put_both_..._demo.hdf5`, so the scene and task are in it), a newline, its
first step's language instruction, a newline and its episode id (`<tfrecord file>__<record index>`, as errors and
`mint data inspect --episodes` name it: one exact demonstration, e.g. for one-shot fine-tuning); `^` and `$` match
at the start and end of each line. An episode is read
when it matches some `include` pattern (or `include` is empty) and no `exclude` pattern. Filters apply where a
run reads a dataset (`canonical_episodes`, the `Loader`), so the trainers' statistics are computed over the
kept episodes too; `mint data inspect` describes the whole dataset.
"""

from __future__ import annotations

import re

from mint_jax.errors import ConfigError

FILE_PATH = "episode_metadata/file_path"


def check_patterns(patterns, field: str) -> tuple[str, ...]:
    """The patterns as a tuple, each compiled once here so a bad one fails at config time (naming it)."""
    if isinstance(patterns, str):
        patterns = (patterns,)
    out = tuple(str(p) for p in patterns or ())
    for p in out:
        try:
            re.compile(p)
        except re.error as e:
            raise ConfigError(f"DatasetSpec.{field}: {p!r} is not a regular expression ({e})") from None
    return out


def active(spec) -> bool:
    return bool(spec.include or spec.exclude)


def episode_key_np(file_path: str, language: str, episode_id: str = "") -> str:
    return f"{file_path}\n{language}\n{episode_id}"


def keep_np(spec, file_path: str, language: str, episode_id: str = "") -> bool:
    """The filter on one episode, in Python (what `keep_tf` computes in the pipeline)."""
    key = episode_key_np(file_path, language, episode_id)
    if spec.include and not any(re.search(p, key, re.M | re.S) for p in spec.include):
        return False
    return not any(re.search(p, key, re.M | re.S) for p in spec.exclude)


def keep_tf(spec, file_path, language, episode_id):
    """tf.bool scalar: whether the episode (its file path, first instruction and id, tf.string scalars) is read."""
    from mint_jax.data._tf import tf

    key = tf.strings.join([file_path, "\n", language, "\n", episode_id])

    def search(p):
        return tf.strings.regex_full_match(key, f"(?ms).*(?:{p}).*")

    keep = tf.constant(True)
    if spec.include:
        keep = tf.reduce_any(tf.stack([search(p) for p in spec.include]))
    for p in spec.exclude:
        keep = tf.logical_and(keep, tf.logical_not(search(p)))
    return keep


def parse_keys(spec) -> tuple[str, ...]:
    """The episode-level keys a reader must parse for this spec's filter."""
    return (FILE_PATH,) if active(spec) else ()


def keep_episode_tf(spec, episode):
    """`keep_tf` on a canonical episode (`standardize.make_standardize_fn`'s, parsed with `parse_keys`)."""
    from mint_jax.data._tf import tf

    first = tf.concat([episode["language"], tf.constant([""])], axis=0)[0]
    return keep_tf(spec, episode["metadata"][FILE_PATH], first, episode["episode_id"])
