"""Safe file output: atomic writes that never overwrite an input."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import FormatError


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return pa.resolve() == pb.resolve()


def check_not_input(path: str | os.PathLike[str], inputs: tuple[str, ...] | list[str]) -> None:
    """Refuse to write ``path`` if it is one of the input files."""
    for src in inputs:
        if src and same_file(path, src):
            raise FormatError("refusing to overwrite an input file", where=str(path),
                              hint="choose another output path")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], inputs: tuple[str, ...] | list[str] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it onto ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    target = Path(path)
    check_not_input(target, inputs)
    if target.parent and not target.parent.exists():
        raise FormatError("the output folder does not exist", where=str(target))
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix,
                               dir=str(target.parent or "."))
    os.close(fd)
    # mkstemp makes the file 0600; give it the mode a plain open() would (umask applied).
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_text(path: str | os.PathLike[str], hint: str = "save it as UTF-8") -> str:
    """A UTF-8 text file (a BOM is dropped), or a FormatError naming the file and the cause."""
    where = str(path)
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise FormatError("file not found", where=where) from None
    except IsADirectoryError:
        raise FormatError("is a folder, not a file", where=where) from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"is not UTF-8 text ({exc.reason} at byte {exc.start})", where=where,
                          hint=hint) from None
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror}", where=where) from None


def write_text_atomic(path: str | os.PathLike[str], text: str,
                      inputs: tuple[str, ...] | list[str] = ()) -> None:
    with atomic_path(path, inputs) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes,
                       inputs: tuple[str, ...] | list[str] = ()) -> None:
    with atomic_path(path, inputs) as tmp:
        tmp.write_bytes(data)
