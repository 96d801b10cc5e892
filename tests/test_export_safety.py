"""Every file exporter writes atomically and never overwrites the program's input."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from factories import sample_program
from lrplan import exporters
from lrplan.errors import FormatError

FILES = {"json": "out file.json", "xml": "out.lrp.xml", "qif": "out.qif", "dmis": "out.dmi", "png": "out.png"}


@pytest.mark.parametrize("fmt", ["json", "xml", "qif", "dmis"])
def test_a_failed_write_keeps_the_target(fmt: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / FILES[fmt]
    path.write_bytes(b"previous")

    def half_then_fail(self: Path, data: Any, *args: Any, **kwargs: Any) -> int:
        with open(self, "wb") as fh:  # half the file reaches the disk, then the disk is full
            fh.write((data.encode() if isinstance(data, str) else data)[: len(data) // 2])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_bytes", half_then_fail)
    monkeypatch.setattr(Path, "write_text", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        exporters.write(sample_program(), path)
    monkeypatch.undo()
    assert path.read_bytes() == b"previous"
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left


@pytest.mark.parametrize("fmt", sorted(FILES))
def test_refuses_to_overwrite_the_input(fmt: str, tmp_path: Path) -> None:
    src = tmp_path / f"cell {FILES[fmt]}"
    src.write_bytes(b"input")
    assert exporters.format_for(src).name == fmt
    with pytest.raises(FormatError, match="refusing to overwrite an input"):
        exporters.write(sample_program(source=str(src)), src)
    assert src.read_bytes() == b"input"
    assert [p.name for p in tmp_path.iterdir()] == [src.name]
