"""The commands' outputs: checked before the work, written as one set, listed after.

Every output of one run carries the run identity (:mod:`lrplan.exporters.identity`) and
is written in one :func:`lrplan.files.io.output_set`: temporary files first, then a
journalled rename of all of them and the folder's manifest (docs/operations.md). Before a
run writes into a folder, :func:`prepare_folders` finishes a killed run's renames there,
removes its temporary files and says when the folder's set is mixed. Both hold the
folder's lock (:func:`folders_locked`): two runs writing into one folder take turns.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger("lrplan")

USD_SUFFIXES = (".usda", ".usdc", ".usd", ".usdz")
#: each output folder's lock file (fcntl.flock): held while a run repairs the folder or writes
#: its set there; it names the run holding it, and is empty when no run does
LOCK_FILE = ".lrplan.lock"
#: the commands that write into output folders (named in the lock file)
WRITING_COMMANDS = ("plan", "demo", "batch", "sweep", "import-step")


class Stopped(Exception):
    """Ctrl-C or the time limit before there was anything to write: exit 3, message as given."""


class WriteInterrupted(Exception):
    """Ctrl-C while the outputs were written. ``committed``: the new set is whole on disk
    (the renames had begun, Ctrl-C waited for them), else nothing was changed."""

    def __init__(self, committed: bool, files: Sequence[str]):
        super().__init__("interrupted while writing the outputs")
        self.committed = committed
        self.files = list(files)

    def on_disk(self) -> str:
        if self.committed:
            return f"interrupted after the outputs were written: all {len(self.files)} files are the new set"
        return "interrupted while writing the outputs: none was written or changed (the earlier files stay)"


def write_all(planned: Any, outputs: Sequence[str], usd_stage: str | None = None) -> list[str]:
    """Write every output, all or none, and return every file written (companions included:
    a USD plan's root stage and cell stage). ``usd_stage``: the stage a USD plan goes over
    (default: the cell's own USD source; a YAML cell's geometry is written beside the plan)."""
    from .. import exporters
    from ..exporters.identity import run_identity
    from ..files.io import output_set

    state = None
    try:
        with folders_locked(all_output_files(outputs)), output_set(run_identity(planned.program)) as state:
            for out in outputs:
                fmt = exporters.format_for(out)
                options: dict[str, Any] = {}
                if fmt.name in ("png", "html"):
                    options["visibility"] = planned.visibility
                if fmt.name == "html":
                    options["cell"] = planned.cell
                source = str(getattr(planned.cell, "source", "") or "")
                if fmt.name == "usd" and (usd_stage or source.lower().endswith(USD_SUFFIXES)):
                    options["stage_path"] = usd_stage or source
                elif fmt.name == "usd":  # a YAML cell: its geometry is written as USD too
                    options["cell"] = planned.cell
                fmt.write(planned.program, out, **options)
    except KeyboardInterrupt:
        committed = bool(state is not None and state.committed)
        files = [str(t) for t in state.targets] if state is not None else []
        raise WriteInterrupted(committed, files if committed else []) from None
    return [str(t) for t in state.targets]


def root_stage(files: Sequence[str]) -> str | None:
    """The USD file to open among those written: the root stage (plan over the cell)."""
    return next((f for f in files if Path(f).stem.endswith("_root") and f.lower().endswith(USD_SUFFIXES)),
                None)


def all_output_files(outputs: Sequence[str]) -> list[str]:
    """The files the outputs may make: a USD plan layer also writes its root and cell stages."""
    from .. import exporters

    files: list[str] = []
    for out in outputs:
        if exporters.format_for(out).name == "usd":
            from ..exporters import usd as usd_export

            files += [str(p) for p in (*usd_export.output_paths(out), usd_export.cell_stage_path(out))]
        else:
            files.append(out)
    return files


def check_outputs(outputs: Sequence[str], inputs: Sequence[str]) -> None:
    """Program outputs: a known format, and :func:`check_files` of every file they make."""
    check_files(all_output_files(outputs), inputs)


def check_files(files: Sequence[str], inputs: Sequence[str]) -> None:
    """Fail before the work, not after: a writable file in a writable folder, no existing
    folder, not named twice, none of the inputs."""
    from ..files.io import check_outputs as check

    check(files, inputs)


def make_folders(outputs: Sequence[str]) -> None:
    """Create the outputs' missing folders (as ``demo`` and ``batch`` create theirs)."""
    from ..errors import FormatError

    for folder in sorted({Path(o).parent for o in outputs if str(Path(o).parent)}):
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise FormatError("the output folder is a file", where=str(folder)) from None
        except OSError as exc:
            raise FormatError(f"cannot create the output folder: {exc.strerror or exc}",
                              where=str(folder)) from None


def prepare_folders(files: Sequence[str]) -> list[str]:
    """Before writing into the files' folders: finish a killed run's renames, remove its
    temporary files, and say when a folder's set is mixed; the messages (also logged)."""
    from ..files.io import check_manifest, recover_folder

    notes: list[str] = []
    with folders_locked(files):
        for folder in sorted({str(Path(f).resolve().parent) for f in files}):
            notes += recover_folder(folder)
            notes += check_manifest(folder)
    for note in notes:
        log.warning("%s", note)
    return notes


@contextlib.contextmanager
def folders_locked(files: Sequence[str]) -> Iterator[None]:
    """Hold the lock of every folder the files are in (``.lrplan.lock``, fcntl.flock, in a
    fixed order) while the body runs: another lrplan run writing into one of them waits,
    and says which run it waits for (the lock file names its holder). The lock file is
    there only while a run holds it (removed before the lock is let go; a killed run's is
    taken over by the next). Where the file system cannot lock (some network file
    systems) or the platform has no flock (Windows), the run goes on unlocked and says so."""
    import os

    held: list[tuple[int, Path]] = []
    try:
        for folder in sorted({Path(f).resolve().parent for f in files}):
            fd = _lock(folder / LOCK_FILE)
            if fd is not None:
                held.append((fd, folder / LOCK_FILE))
        yield
    finally:
        for fd, path in reversed(held):
            with contextlib.suppress(OSError):
                path.unlink()   # while still holding it: a waiting run then locks a new file
            os.close(fd)        # releases the lock


def _lock(path: Path) -> int | None:
    """The open, locked lock file ``path`` (waiting for its holder, named once); None when
    the file system or the platform cannot lock (Windows has no flock)."""
    import os
    import socket
    import sys

    try:
        import fcntl
    except ImportError:
        log.info("%s: this platform has no fcntl.flock; writing without the folder lock", path.parent)
        return None

    said = False
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            if not _try_lock(fd):
                other = os.pread(fd, 300, 0).decode("utf-8", "replace").strip() or "another lrplan run"
                if not said:
                    log.warning("%s: waiting for %s, which is writing into this folder", path.parent, other)
                    said = True
                fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            os.close(fd)
            log.warning("%s: cannot lock the folder (%s); writing without the lock", path.parent,
                        exc.strerror or exc)
            return None
        except BaseException:   # Ctrl-C while waiting
            os.close(fd)
            raise
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if not same:  # its holder removed it while this run waited: lock the file there now
            os.close(fd)
            continue
        command = next((a for a in sys.argv[1:] if a in WRITING_COMMANDS), "")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"lrplan {command} (pid {os.getpid()} on {socket.gethostname()})\n"
                  .replace("  ", " ").encode(), 0)
        return fd


def _try_lock(fd: int) -> bool:
    """Lock without waiting: False when another process holds the lock."""
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True
