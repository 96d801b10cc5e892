"""The cell prim's settings: :func:`turntable_path` (the ``inspection:turntable`` relationship)
and :class:`CellSettings` (the LrInspectionCellAPI attributes through the settings table: the
turntable, track, sensor, sampling, visibility, instrument, registration and budget, in mm
and the cell frame).
"""

from __future__ import annotations

import math
from typing import Any

from lrplan.errors import CellError
from lrplan.files.usdschema import (
    CELL_API,
    TURNTABLE_REL,
)
from lrplan.model.cell import (
    Sampling,
    Sensor,
    Track,
    Turntable,
    VisibilityOptions,
)
from lrplan.model.instrument import (
    Budget,
    Instrument,
    Registration,
    check_budget_value,
    check_instrument_value,
    instrument_nonzero,
    validate_registration,
)
from lrplan.model.settings import SETTINGS, UNITS, Setting

from .attributes import Attributes, StageFrame


def turntable_path(attrs: Attributes, stage: Any, root: Any) -> Any:
    """The path of the prim the cell prim's ``inspection:turntable`` targets."""
    rel = root.GetRelationship(TURNTABLE_REL)
    if not rel:
        if root.GetAttribute(TURNTABLE_REL):
            raise attrs.fail(root, TURNTABLE_REL, "must be a relationship, not an attribute")
        raise attrs.fail(root, TURNTABLE_REL, "is missing",
                         hint="add 'rel inspection:turntable = </path/to/table>' naming the prim "
                              "under which geometry rotates")
    targets = rel.GetTargets()
    if len(targets) != 1:
        raise attrs.fail(root, TURNTABLE_REL,
                         "has no target" if not targets else f"has {len(targets)} targets, needs one",
                         hint="target the prim under which geometry rotates, e.g. "
                              "'rel inspection:turntable = </Cell/Table>'")
    target = stage.GetPrimAtPath(targets[0])
    if not target or not target.IsValid():
        raise attrs.fail(root, TURNTABLE_REL, f"targets {targets[0]}, which does not exist")
    return target.GetPath()


class CellSettings:
    """The LrInspectionCellAPI attributes of the cell prim, in mm and the cell frame."""

    def __init__(self, attrs: Attributes, root: Any, frame: StageFrame) -> None:
        self.a, self.root, self.frame = attrs, root, frame

    def _setting(self, s: Setting) -> Any:
        """One setting of the table, read as its unit kind says (lengths → mm, cell frame)."""
        a, root, name, d = self.a, self.root, s.usd, s.default
        if s.unit in ("length", "speed"):
            value = a.number(root, name, math.nan)
            return d if math.isnan(value) else self.frame.length(float(value))
        if s.unit in ("point", "offset"):
            v = a.vector(root, name, UNITS[s.unit].usd_type)
            return d if v is None else self.frame.point(v)
        if s.unit == "direction":
            v = a.vector(root, name, "vector3d")
            return self.frame.vector(d if v is None else v)
        if s.unit == "frame":
            rows = a.array(root, name, (3, 3), "matrix3d")
            return None if rows is None else self.frame.vector(rows)
        if s.unit == "flag":
            return a.flag(root, name, d)
        if s.unit == "count":
            return a.optional_int(root, name) if d is None else int(a.number(root, name, d, integer=True))
        if s.unit == "text":
            return a.text(root, name, d)
        if d is None:  # an optional number: unauthored is unset
            value = a.number(root, name, math.nan)
            return None if math.isnan(value) else float(value)
        return float(a.number(root, name, d))

    def _group(self, group: str) -> dict[str, Any]:
        """The settings of one group of the table (lrplan.model.settings), by field."""
        return {s.field: self._setting(s) for s in SETTINGS if s.group == group}

    def turntable(self) -> Turntable:
        return Turntable(**self._group("turntable"))

    def track(self) -> Track:
        return Track(**self._group("track"))

    def sensor(self) -> Sensor:
        return Sensor(**self._group("sensor"))

    def sampling(self) -> Sampling:
        return Sampling(**self._group("sampling"))

    def _checked(self, check: Any, key: str, name: str, value: Any) -> Any:
        """``check(key, value, where)`` with its CellError naming this prim's attribute."""
        try:
            return check(key, value, self.a.where(self.root, name))
        except CellError as exc:
            raise self.a.fail(self.root, name, exc.message.replace(key, "the value", 1),
                              hint=f"see the attribute's doc in the {CELL_API} schema") from None

    def instrument(self) -> Instrument:
        """The laser-radar noise model (µm, µm/m, µrad, degrees whatever the stage units)."""
        values = dict[str, Any]()
        for s in SETTINGS:
            if s.group == "instrument":
                value = self._setting(s)
                values[s.field] = None if value is None else \
                    self._checked(check_instrument_value, s.field, s.usd, value)
        inst = Instrument(**values)
        if not instrument_nonzero(inst):
            raise self.a.fail(self.root, "inspection:instrument",
                              "the range and transverse uncertainties cannot all be zero",
                              hint="give the instrument's datasheet MPEs or standard uncertainties (1σ)")
        return inst

    def registration(self, sphere_names: list[str]) -> Registration:
        """The registration strategy and the spheres' calibration (µm whatever the stage units)."""
        reg = Registration(**self._group("registration"))
        name = "inspection:registration:strategy"
        try:
            return validate_registration(reg, sphere_names, self.a.where(self.root, name))
        except CellError as exc:
            raise self.a.fail(self.root, name, exc.message, hint=exc.hint) from None

    def budget(self) -> Budget:
        """The cell-wide budget (U95 length in stage units → mm); per-feature budgets are the features'."""
        d, values = Budget(), dict[str, Any]()
        for key, name, kind in ((s.field, s.usd, s.unit) for s in SETTINGS if s.group == "budget"):
            default = getattr(d, key)
            if kind == "flag":
                value: Any = self.a.flag(self.root, name, default)
            elif kind == "length":
                value = self.a.number(self.root, name, math.nan)
                value = default if math.isnan(value) else value
            else:
                value = self.a.number(self.root, name, default, integer=kind == "count")
            value = self._checked(check_budget_value, key, name, value)
            values[key] = self.frame.length(value) if kind == "length" and value is not None else value
        return Budget(**values)

    def visibility(self) -> VisibilityOptions:
        return VisibilityOptions(**self._group("visibility"))

    def settings(self) -> dict[str, Any]:
        """Keyword arguments of :class:`Cell` besides geometry, spheres and features."""
        return dict(
            name=self.a.text(self.root, "inspection:cellName", "") or self.root.GetName(),
            turntable=self.turntable(), track=self.track(), sensor=self.sensor(),
            sampling=self.sampling(), visibility=self.visibility(),
            instrument=self.instrument(), budget=self.budget(), **self._group(""),
        )
