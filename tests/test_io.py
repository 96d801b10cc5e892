"""Atomic writes: the target is replaced whole or not at all, inputs are never overwritten."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from lrplan.errors import FormatError
from lrplan.io import atomic_path, write_text_atomic


def test_atomic_write_replaces_whole(tmp_path: Path) -> None:
    p = tmp_path / "out file.txt"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("disk full")
    assert p.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["out file.txt"]  # no temp file left behind
    write_text_atomic(p, "new ✓")
    assert p.read_text(encoding="utf-8") == "new ✓"


def test_mode_follows_the_umask(tmp_path: Path) -> None:
    old = os.umask(0o022)
    try:
        p = tmp_path / "x.txt"
        write_text_atomic(p, "x")
        assert (p.stat().st_mode & 0o777) == 0o644
    finally:
        os.umask(old)


def test_refuses_to_overwrite_an_input(tmp_path: Path) -> None:
    src = tmp_path / "cell.yaml"
    src.write_text("name: x")
    with pytest.raises(FormatError, match="overwrite an input"):
        write_text_atomic(tmp_path / "." / "cell.yaml", "oops", inputs=[str(src)])
    assert src.read_text() == "name: x"


def test_missing_folder(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="folder does not exist"):
        write_text_atomic(tmp_path / "nope" / "x.txt", "x")
