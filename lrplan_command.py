"""The ``lrplan`` console command's first module: Ctrl-C is handled from its first line.

The console script imports this module and calls :func:`main`. It lives outside the
``lrplan`` package on purpose: importing ``lrplan.anything`` runs the package's
``__init__`` first, and nothing of lrplan, numpy or USD should load before the SIGINT
handler is in place. So importing this module installs the handler, with its first two
statements (``_signal`` and ``os`` are loaded by Python's own start-up, on every platform:
importing them costs nothing); it is meant for the console script only.

Until the command has installed its own handler (:func:`lrplan.app.cli.main`: a Ctrl-C
then stops the work where it is and reports what is on disk), a Ctrl-C exits at once
with one line, ``lrplan: interrupted; nothing written``, exit code 3, and with ``--json``
the one JSON object: nothing has been read or written yet, so there is nothing to
unwind. The handler exits from the signal itself rather than raising KeyboardInterrupt,
because an import may swallow that (trimesh's optional imports catch BaseException).

What runs before this module's first line is Python's own start-up (its ``site``
import) and the console script's first lines; docs/operations.md measures that window.
"""

import _signal
import os
import sys

#: the exit code of a Ctrl-C (lrplan.app.console.EXIT_LIMIT; not imported: this loads first)
EXIT_INTERRUPTED = 3
MESSAGE = "interrupted; nothing written"


def interrupted_while_starting(signum: int, frame: object) -> None:
    """SIGINT before the command's own handler: the one line (and JSON object), exit 3."""
    os.write(2, f"lrplan: {MESSAGE}\n".encode())
    if "--json" in sys.argv[1:]:
        os.write(1, f'{{"status": "interrupted", "error": "{MESSAGE}", "exit_code": {EXIT_INTERRUPTED}}}\n'
                    .encode())
    os._exit(EXIT_INTERRUPTED)


_signal.signal(_signal.SIGINT, interrupted_while_starting)


def main() -> int:
    """The ``lrplan`` command: this module's handler (again), then the command (its exit code)."""
    _signal.signal(_signal.SIGINT, interrupted_while_starting)
    from lrplan.app.cli import main as command  # installs the command's handler first thing

    return command()


if __name__ == "__main__":
    sys.exit(main())
