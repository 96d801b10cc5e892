"""Errors lrplan raises for bad input.

A :class:`LrplanError` is a *user* error: its message says which file, prim, key or
feature is wrong, what is wrong and what to do. The CLI prints it without a
traceback and exits with status 1. Anything else escaping is a bug in lrplan.
"""

from __future__ import annotations


class LrplanError(Exception):
    """Bad input or an impossible request, explained for the user."""

    def __init__(self, message: str, *, where: str | None = None, hint: str | None = None):
        self.where = where
        self.hint = hint
        text = f"{where}: {message}" if where else message
        if hint:
            text = f"{text} ({hint})"
        super().__init__(text)


class CellError(LrplanError):
    """The cell (geometry, kinematics, features, spheres) is invalid."""


class FormatError(LrplanError):
    """A file cannot be read or written in the requested format."""


class SolverError(LrplanError):
    """The solver could not run (not: the problem is infeasible, which is a result)."""
