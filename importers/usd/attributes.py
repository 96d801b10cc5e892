"""Typed reads of a prim's attributes and the stage frame: :class:`Attributes` (authored
default-time values by name, every problem a FormatError naming ``file: /prim.attribute``)
and :class:`StageFrame` (stage world → cell frame: the cell prim's transform, the up axis,
metersPerUnit → mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from lrplan.errors import FormatError
from lrplan.files import usdfile
from lrplan.files.usdschema import (
    StageUnits,
)
from lrplan.model.cell import (
    FloatArray,
    IntArray,
)

_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # row vectors


def _type_name(attr: Any) -> str:
    """The authored type of an attribute (the strongest spec's, not the schema's)."""
    try:
        stack = attr.GetPropertyStack()
        return str(stack[0].typeName if stack else attr.GetTypeName())
    except Exception:  # noqa: BLE001 - only used in messages
        return "?"


class Attributes:
    """Typed reads of authored default-time attribute values, by name (no schema needed).

    Every problem is a FormatError naming ``source: /prim/path.attribute``.
    """

    def __init__(self, source: str) -> None:
        from pxr import Tf, Usd

        self.source = source
        self.time = Usd.TimeCode.Default()
        self._tf_error = Tf.ErrorException

    def where(self, prim: Any, prop: str | None = None) -> str:
        path = str(prim.GetPath()) if prim is not None else ""
        return f"{self.source}: {path}{'.' + prop if prop else ''}"

    def fail(self, prim: Any, prop: str | None, message: str, hint: str | None = None) -> FormatError:
        return FormatError(message, where=self.where(prim, prop), hint=hint)

    def authored(self, prim: Any, name: str) -> Any:
        """The authored default-time value of attribute ``name``, or None."""
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            if prim.GetRelationship(name):
                raise self.fail(prim, name, "is a relationship, expected an attribute")
            return None
        try:
            value = attr.Get(self.time)
        except self._tf_error as exc:
            raise self.fail(prim, name, f"cannot be read: {usdfile.tf_message(exc)}") from None
        if value is None:
            raise self.fail(prim, name, "has no value at the default time (only time samples?)",
                            hint="author a default value")
        return value

    def _wrong(self, prim: Any, name: str, want: str, value: Any = None, show: bool = True) -> FormatError:
        got = _type_name(prim.GetAttribute(name)) + (f" {value!r}" if show else "")
        return self.fail(prim, name, f"must be {want}, got {got}")

    def number(self, prim: Any, name: str, default: float, *, integer: bool = False) -> float:
        value = self.authored(prim, name)
        if value is None:
            return default
        if isinstance(value, bool) or not isinstance(value, int | float) or (
                integer and not isinstance(value, int)):
            raise self._wrong(prim, name, "an int" if integer else "a double", value)
        if not math.isfinite(value):
            raise self.fail(prim, name, f"is not a finite number ({value!r})")
        return value

    def optional_int(self, prim: Any, name: str) -> int | None:
        if self.authored(prim, name) is None:
            return None
        return int(self.number(prim, name, 0, integer=True))

    def flag(self, prim: Any, name: str, default: bool) -> bool:
        value = self.authored(prim, name)
        if value is None:
            return default
        if not isinstance(value, bool):
            raise self._wrong(prim, name, "a bool", value)
        return value

    def text(self, prim: Any, name: str, default: str) -> str:
        value = self.authored(prim, name)
        if value is None:
            return default
        if not isinstance(value, str):
            raise self._wrong(prim, name, "a string", value)
        return value

    def array(self, prim: Any, name: str, shape: tuple[int, ...], what: str,
              default: FloatArray | None = None, required: bool = False) -> FloatArray | None:
        """A float64 array of ``shape`` (-1 = any length), finite."""
        value = self.authored(prim, name)
        if value is None:
            if required:
                raise self.fail(prim, name, f"is missing (expected {what})", hint=f"author {what} {name}")
            return default
        if isinstance(value, str | bool | int | float):
            raise self._wrong(prim, name, what, show=False)
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise self._wrong(prim, name, what, show=False) from None
        if len(shape) == 2 and shape[0] == -1 and arr.size == 0:
            arr = arr.reshape(0, shape[1])
        if arr.ndim != len(shape) or any(s not in (-1, a) for s, a in zip(shape, arr.shape, strict=True)):
            raise self._wrong(prim, name, what, show=False)
        if not np.all(np.isfinite(arr)):
            raise self.fail(prim, name, "contains NaN or infinite values")
        return arr

    def vector(self, prim: Any, name: str, what: str) -> FloatArray | None:
        """An optional 3-vector."""
        return self.array(prim, name, (3,), what)

    def int_array(self, prim: Any, name: str, required: bool) -> IntArray:
        value = self.authored(prim, name)
        if value is None:
            if required:
                raise self.fail(prim, name, "is missing (expected int[])")
            return np.zeros(0, dtype=np.int64)
        if isinstance(value, str | bool | int | float):
            raise self._wrong(prim, name, "int[]", show=False)
        try:
            arr = np.asarray(value)
        except (TypeError, ValueError):
            raise self._wrong(prim, name, "int[]", show=False) from None
        if arr.ndim != 1 or (arr.size and arr.dtype.kind not in "iu"):
            raise self._wrong(prim, name, "int[]", show=False)
        return arr.astype(np.int64)


def _is_identity(m: FloatArray) -> bool:
    return bool(np.array_equal(m, np.eye(4)))


@dataclass
class StageFrame:
    """Maps stage world coordinates into the cell frame (Z-up, mm), row-vector convention."""

    world_to_cell: FloatArray  # 4×4 (stage units)
    up: FloatArray  # 3×3 up-axis conversion
    mm_per_unit: float
    trivial: bool = field(init=False)

    def __post_init__(self) -> None:
        self.trivial = (_is_identity(self.world_to_cell) and np.array_equal(self.up, np.eye(3))
                        and self.mm_per_unit == 1.0)

    @classmethod
    def of(cls, units: StageUnits, cell_to_world: FloatArray | None) -> StageFrame:
        """The frame of a stage in ``units`` whose cell prim has local-to-world ``cell_to_world``."""
        up = _Y_UP_TO_Z_UP if units.up_axis == "Y" else np.eye(3)
        if cell_to_world is None or _is_identity(cell_to_world):
            w2c = np.eye(4)
        else:
            w2c = np.asarray(np.linalg.inv(cell_to_world), dtype=np.float64)
        return cls(w2c, up, units.mm_per_unit)

    def affine(self, local_to_world: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        """Linear part L (3×3) and translation t (3,) with p_cell = p_local @ L + t."""
        a = local_to_world @ self.world_to_cell
        exact = self.trivial and _is_identity(a)
        lin = (a[:3, :3] @ self.up) * self.mm_per_unit
        t = (a[3, :3] @ self.up) * self.mm_per_unit
        return lin, t, exact

    def point(self, p: FloatArray) -> FloatArray:
        return np.asarray(p, dtype=np.float64) @ self.up * self.mm_per_unit

    def vector(self, v: FloatArray) -> FloatArray:
        return np.asarray(v, dtype=np.float64) @ self.up

    def length(self, x: float) -> float:
        return x * self.mm_per_unit
