"""lrplan: optimal station planning for laser-radar inspection cells.

The pipeline: an importer builds a :class:`Cell`; :func:`plan` turns it into a
:class:`Program` (sampling → visibility → pruning → bound → exact solve →
sequencing); an exporter writes the Program.
"""

from __future__ import annotations

import logging

from .cell import Cell, Feature, MeshPart, Sensor, ToolingSphere, Track, Turntable
from .errors import CellError, FormatError, LrplanError
from .program import Program, Station


def __getattr__(name: str) -> object:
    # The pipeline pulls in the solver and ray engines: load it on first use only.
    if name in ("load", "plan", "run", "export", "plan_stage"):
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'lrplan' has no attribute {name!r}")

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())


def _register_usd_schema() -> None:
    # Must run before the host's first Usd.Stage; a host that opened one earlier still
    # imports (the attributes are read without the schema), see lrplan.usdschema.
    try:
        from . import usdschema
    except ModuleNotFoundError as exc:
        if exc.name not in (f"{__name__}.usdschema", "pxr"):
            raise
        return
    usdschema.register()


_register_usd_schema()

__all__ = [
    "Cell", "Feature", "MeshPart", "Sensor", "ToolingSphere", "Track", "Turntable",
    "CellError", "FormatError", "LrplanError", "Program", "Station", "__version__",
    "load", "plan", "run", "export", "plan_stage",
]
