"""`mint_jax/files.py`: atomic writes (the mode a plain write gives, nothing left behind on failure), figures."""

import os
import stat

import pytest

from mint_jax.files import atomic_write_bytes, atomic_write_text, figure, save_figure


def test_atomic_write_gives_the_mode_of_a_plain_write(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a" / "x.json", "{}")
        (tmp_path / "plain.json").write_text("{}")
    finally:
        os.umask(old)
    mode = stat.S_IMODE((tmp_path / "a" / "x.json").stat().st_mode)
    assert mode == stat.S_IMODE((tmp_path / "plain.json").stat().st_mode) == 0o644
    assert (tmp_path / "a" / "x.json").read_text() == "{}"


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "x.bin"
    atomic_write_bytes(p, b"old")

    with pytest.raises(TypeError):
        atomic_write_bytes(p, object())  # f.write fails after the temporary file exists
    assert p.read_bytes() == b"old"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.bin"]


def test_save_figure_writes_a_png(tmp_path):
    fig = figure(2, 1)
    fig.add_subplot(1, 1, 1).plot([0, 1], [1, 0])
    p = save_figure(fig, tmp_path / "f.png", dpi=50)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
