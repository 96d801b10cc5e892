"""The QIF document put together: :func:`to_element` (every section in order), :func:`dumps` (checked
bytes with the run identity) and :func:`write` (atomic).
"""

from __future__ import annotations

import logging
import os

from lrplan.assembly.program import Program, for_output, program_inputs
from lrplan.errors import FormatError
from lrplan.files.io import atomic_path
from lxml import etree

from .base import _Q, QIF_NS, _Builder, _units
from .characteristics import _characteristics, _datum_definitions, _datum_frames, _standards
from .features import _features
from .header import (
    _assign_ids,
    _coordinate_systems,
    _external_references,
    _left_out_comments,
    _product,
    _resources,
    qpid,
)
from .plan import _plan
from .schema import check_document

log = logging.getLogger(__name__)


def to_element(program: Program) -> etree._Element:
    """The QIF document of a program (validates against the QIF 3.0 XSD set).

    The program is written as :func:`lrplan.assembly.program.for_output` rounds it, so the same
    program always gives the same bytes.
    """
    program = for_output(program)
    c = program.cell
    b = _Builder()
    ids = _assign_ids(b, program)
    root = etree.Element(_Q + "QIFDocument", {"versionQIF": "3.0.0", "idMax": "0"}, nsmap={None: QIF_NS})
    b.sub(root, "QPId", qpid(program))
    header = b.sub(root, "Header")
    app = b.sub(header, "Application")
    b.sub(app, "Name", "lrplan")
    b.sub(app, "Organization", "lrplan (open source)")
    b.sub(header, "Description",
          f"Laser-radar measurement program for cell {c.name!r}: {program.n_stations} stations, "
          f"status {program.status}, cycle {program.cycle_s!r} s")
    _left_out_comments(header, program)
    _external_references(b, root, program)
    if program.characteristics:
        _standards(b, root, program, ids)
    _units(b, root)
    if program.datums or any(f.kind == "datum_target" for f in program.features):
        _datum_definitions(b, root, program, ids)
    if program.stations:
        _coordinate_systems(b, root, program, ids)
    if program.datum_frames:
        _datum_frames(b, root, program, ids)
    _resources(b, root, program, ids)
    if program.features or program.spheres:
        _product(b, root, program, ids)
        _features(b, root, program, ids)
    if program.characteristics:
        _characteristics(b, root, program, ids)
    if program.stations:
        _plan(b, root, program, ids)
    root.set("idMax", str(b.last_id))
    return root


def dumps(program: Program) -> bytes:
    """The QIF document as UTF-8 bytes; raises if :func:`check_document` finds a problem (a bug)."""
    try:
        root = to_element(program)
    except ValueError as exc:  # lxml refuses control characters in names
        raise FormatError(f"a name cannot be written to QIF: {exc}", where="program",
                          hint="remove control characters from names") from None
    problems = check_document(root)
    if problems:
        raise AssertionError("QIF exporter produced an inconsistent document: " + "; ".join(problems[:5]))
    from lrplan.exporters.identity import run_identity

    tree = etree.ElementTree(root)  # the run identity: a comment before the root element
    root.addprevious(etree.Comment(f" lrplan run {run_identity(program)} "))
    data: bytes = etree.tostring(tree, xml_declaration=True, encoding="UTF-8", pretty_print=True)
    return data


def write(program: Program, path: str | os.PathLike[str]) -> None:
    """Write the QIF 3.0 plan atomically; never over the program's input."""
    data = dumps(program)
    with atomic_path(path, inputs=program_inputs(program)) as tmp:
        tmp.write_bytes(data)
    log.info("wrote %s (%d stations)", path, program.n_stations)
