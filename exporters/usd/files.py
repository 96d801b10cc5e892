"""The files of a USD plan (:func:`write`, :func:`read`): the plan layer, the root stage that
sublayers it over the cell stage (or a cell stage written from the cell), the flattened copy,
each written atomically and never over an input; reading the stored program back.
"""

from __future__ import annotations

import json as _json
import logging
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from lrplan.assembly.inputs import cell_inputs
from lrplan.assembly.program import Program, program_inputs
from lrplan.errors import FormatError, LrplanError
from lrplan.exporters import json as program_json
from lrplan.exporters.identity import RUN_KEY, run_identity
from lrplan.files import usdfile
from lrplan.files.io import atomic_path, check_not_input
from lrplan.files.usdschema import (
    MILLIMETRES_Z_UP,
    USD_WRITABLE_EXTENSIONS,
    StageUnits,
    resolve_units,
)
from lrplan.model.cell import Cell

from .authoring import PROGRAM_KEY, annotate
from .checks import check_prims
from .frame import DEFAULT_ROOT, cell_root_prim

log = logging.getLogger(__name__)


def _is_usd(path: str | os.PathLike[str]) -> bool:
    return Path(path).suffix.lower() in USD_WRITABLE_EXTENSIONS


def output_paths(path: str | os.PathLike[str]) -> tuple[Path, Path, Path]:
    """(plan layer, root stage, flattened copy) for a plan layer path."""
    p = Path(path)
    return p, p.with_name(f"{p.stem}_root{p.suffix}"), p.with_name(f"{p.stem}_flat.usda")


def cell_stage_path(path: str | os.PathLike[str]) -> Path:
    """Where :func:`write` puts the cell's geometry when the cell is not a USD stage."""
    p = Path(path)
    return p.with_name(f"{p.stem}_cell{p.suffix}")


def _stage_metadata(layer: Any, default_prim: str, units: StageUnits) -> None:
    layer.defaultPrim = default_prim
    layer.pseudoRoot.SetInfo("metersPerUnit", float(units.meters_per_unit))
    layer.pseudoRoot.SetInfo("upAxis", units.up_axis)


def _open_layer(path: str | os.PathLike[str]) -> Any:
    from pxr import Sdf, Tf

    where = str(path)
    if not Path(path).is_file():
        raise FormatError("file not found", where=where)
    usdfile.check_file(Path(path))
    try:
        layer = Sdf.Layer.Find(where)
        if layer is not None and not layer.dirty:
            layer.Reload()  # the file may have changed since it was first opened
        elif layer is not None:  # a host's unsaved edits are kept, never discarded
            log.warning("%s has unsaved changes in memory; using them", where)
        else:
            layer = Sdf.Layer.FindOrOpen(where)
    except Tf.ErrorException as exc:
        raise FormatError(f"cannot read this USD file: {usdfile.tf_message(exc)}", where=where) from None
    if layer is None:
        raise FormatError("cannot read this USD file", where=where, hint="is it USD (.usda/.usdc)?")
    return layer


class _Input:
    """The cell stage the plan goes over: its file, layer, stage, default prim and units.

    ``stage``: the stage in memory (a cell written with the plan; ``path`` is where it
    goes), else it is opened from ``path``.
    """

    def __init__(self, path: str | os.PathLike[str], stage: Any = None) -> None:
        from lrplan.files import usdschema
        from pxr import Usd

        self.path = Path(path)
        self.layer = _open_layer(path) if stage is None else stage.GetRootLayer()
        self.stage = Usd.Stage.Open(self.layer) if stage is None else stage
        usdschema.check_composition(self.stage, str(path))
        dp = self.stage.GetDefaultPrim()
        self.default_prim = dp.GetName() if dp else DEFAULT_ROOT
        self.units = resolve_units(self.stage, cell_root_prim(self.stage), str(path))
        self.files = usdschema.source_files(self.stage) if stage is None else []


def write(program: Program, path: str | os.PathLike[str], *,
          stage_path: str | os.PathLike[str] | None = None, flatten: bool = False,
          cell: Cell | None = None) -> None:
    """Write the plan layer ``path``, the root stage and the cell stage or flattened copy, atomically.

    ``stage_path``: the cell's USD stage to annotate (default: the program's source when it
    is a USD file). Otherwise, with ``cell``, the cell's geometry is written as
    ``<stem>_cell<ext>`` and annotated. Without either the plan layer stands alone (its
    own /Cell, mm, Z up).
    """
    plan_file, root_file, flat_file = output_paths(path)
    if not _is_usd(plan_file):
        raise FormatError("a USD plan needs a .usda, .usdc or .usd file name", where=str(path))
    source = program.cell.source
    if stage_path is None and source and _is_usd(source) and Path(source).is_file():
        stage_path = source
    cell_file = cell_stage_path(path) if stage_path is None and cell is not None else None
    inputs = [x for x in (*program_inputs(program), str(stage_path) if stage_path else "",
                          *(cell_inputs(cell) if cell is not None else ())) if x]
    outputs = [plan_file, *([root_file] if stage_path or cell_file else []),
               *([cell_file] if cell_file else []), *([flat_file] if flatten else [])]
    for out in outputs:
        check_not_input(out, inputs)
    given = None
    if cell_file is not None and cell is not None:
        from lrplan.exporters.usdcell import cell_stage

        given = _Input(cell_file, cell_stage(cell))  # written below, with the others
    elif stage_path is not None:
        given = _Input(stage_path)
        inputs += given.files
        for out in outputs:
            check_not_input(out, inputs)
    plan, stage = _compose(program, plan_file, root_file, given)
    if cell_file is not None and given is not None:
        given.layer.customLayerData = {**dict(given.layer.customLayerData), RUN_KEY: run_identity(program)}
        with atomic_path(cell_file, inputs) as tmp:
            _export(given.layer, tmp)
    with atomic_path(plan_file, inputs) as tmp:
        _export(plan, tmp)
    if given is not None:
        file_root = _anonymous_layer(root_file)
        rel_input = os.path.relpath(given.path.resolve(), root_file.resolve().parent)
        file_root.subLayerPaths = ["./" + plan_file.name, Path(rel_input).as_posix()]
        _stage_metadata(file_root, given.default_prim, given.units)
        file_root.customLayerData = {RUN_KEY: run_identity(program)}
        with atomic_path(root_file, inputs) as tmp:
            _export(file_root, tmp)
    if flatten:
        flat = stage.Flatten()
        _stage_metadata(flat, given.default_prim if given else DEFAULT_ROOT,
                        given.units if given else MILLIMETRES_Z_UP)
        flat.customLayerData = dict(plan.customLayerData)
        with atomic_path(flat_file, inputs) as tmp:
            _export(flat, tmp)
    log.info("wrote %s", ", ".join(str(p) for p in outputs))


def _compose(program: Program, plan_file: Path, root_file: Path, given: _Input | None) -> tuple[Any, Any]:
    """The plan layer annotated in memory, over the input stage when there is one."""
    from pxr import Usd, UsdGeom

    plan = _anonymous_layer(plan_file)
    if given is not None:
        root = _anonymous_layer(root_file)
        root.subLayerPaths = [plan.identifier, given.layer.identifier]
        _stage_metadata(root, given.default_prim, given.units)
        stage = Usd.Stage.Open(root)
        _stage_metadata(plan, given.default_prim, given.units)
    else:
        stage = Usd.Stage.Open(plan)
        _stage_metadata(plan, DEFAULT_ROOT, MILLIMETRES_Z_UP)
        with Usd.EditContext(stage, Usd.EditTarget(plan)):
            UsdGeom.Xform.Define(stage, "/" + DEFAULT_ROOT)
    annotate(program, stage, plan)
    return plan, stage


def _anonymous_layer(path: Path) -> Any:
    from pxr import Sdf

    return Sdf.Layer.CreateAnonymous(f"lrplan{path.suffix.lower() or '.usda'}")


def _export(layer: Any, tmp: Path) -> None:
    from pxr import Tf

    try:
        ok = layer.Export(str(tmp))
    except Tf.ErrorException as exc:
        raise FormatError(f"USD could not write the file: {usdfile.tf_message(exc)}",
                          where=str(tmp)) from None
    if not ok:
        raise FormatError("USD could not write the file", where=str(tmp))


def _stored_program(layers: Iterable[Any]) -> tuple[str | None, Any]:
    for lyr in layers:
        text = dict(lyr.customLayerData).get(PROGRAM_KEY)
        if isinstance(text, str):
            return text, lyr
    return None, None


def read(path: str | os.PathLike[str], *, check: bool = True) -> Program:
    """Read the program back from an annotated stage or plan layer.

    With ``check`` the plan prims are compared with the stored program; a mismatch (the
    annotation was edited after export) is a FormatError naming the prim.
    """
    from pxr import Tf, Usd

    where = str(path)
    layer = _open_layer(path)
    try:
        stage = Usd.Stage.Open(layer)
        text, _found = _stored_program([layer, *stage.GetLayerStack()])
    except (Tf.ErrorException, UnicodeDecodeError) as exc:
        raise FormatError(f"cannot read this USD file: {usdfile.tf_message(exc)}", where=where) from None
    if text is None:
        raise FormatError(f"no lrplan plan in this USD file (customLayerData has no {PROGRAM_KEY!r})",
                          where=where, hint="read the *_plan layer or a stage that sublayers it")
    try:
        data = _json.loads(text)
    except _json.JSONDecodeError as exc:
        raise FormatError(f"the stored program is not valid JSON ({exc.msg})", where=where) from None
    program = program_json.from_dict(data, where)  # checks every key and type (the schema is slow)
    if check:
        try:
            problems = check_prims(stage, program)
        except LrplanError as exc:
            raise FormatError(str(exc), where=where) from None
        except Tf.ErrorException as exc:
            raise FormatError(f"cannot read the plan prims: {usdfile.tf_message(exc)}", where=where) from None
        if problems:
            more = f" and {len(problems) - 3} more" if len(problems) > 3 else ""
            raise FormatError("the plan prims disagree with the stored program: "
                              + "; ".join(problems[:3]) + more, where=where,
                              hint="the annotation was edited after export; plan again or re-export")
    return program
