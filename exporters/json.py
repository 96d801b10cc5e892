"""The lossless JSON program (``.json``): every field of :class:`~lrplan.assembly.program.Program`.

Layout: ``{"format": "lrplan-program", "version": 1, "units": …, "cell": …, "features": …,
"spheres": …, "stations": …, "unreached": …, <totals and proof>, "stats": [[k, v], …]}``,
field names as in lrplan.assembly.program; units mm, degrees, s. Floats are written with
``repr`` (exact round trip). JSON has no NaN/∞: NaN (a sphere beam's incidence) is
written as ``null`` and read back as :data:`math.nan` — the same object each time, so
``read(write(p)) == p`` holds whenever ``p`` used :data:`math.nan` too (dataclass
equality compares tuples, which short-cut on identity); :func:`programs_equal`
compares NaN-aware in every case. ±∞ are written as the strings ``"Infinity"`` /
``"-Infinity"``. The JSON Schema is ``lrplan/schemas/program.schema.json`` (draft 2020-12).
Keys with a default in lrplan.assembly.program (e.g. a station's ``registration_area_mm2`` and
``registration_depth``) are optional: files written before them read with the defaults.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json as _json
import logging
import math
import os
import types
import typing
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from lrplan.assembly.program import (
    Beam,
    CellInfo,
    FeatureMeasurement,
    NominalFeature,
    NominalGeometry,
    NominalSphere,
    Program,
    SphereMeasurement,
    Station,
    Unreached,
    for_output,
    program_inputs,
)
from lrplan.errors import FormatError
from lrplan.files.io import write_text_atomic

from . import Format, register_format

log = logging.getLogger(__name__)

FORMAT_NAME = "lrplan-program"
FORMAT_VERSION = 1
UNITS = {"length": "mm", "angle": "deg", "time": "s"}
_HEADER_KEYS = ("format", "version", "run", "units")
_DATACLASSES = (Program, CellInfo, NominalFeature, NominalSphere, Station, SphereMeasurement,
                FeatureMeasurement, Beam, Unreached)


def encode_float(x: float) -> float | str | None:
    """A float as JSON can hold it: NaN → None, ±∞ → "Infinity"/"-Infinity"."""
    x = float(x)
    if math.isnan(x):
        return None
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return x


def decode_float(v: object, where: str) -> float:
    """Inverse of :func:`encode_float` (ints accepted); NaN is always :data:`math.nan`."""
    if v is None:
        return math.nan
    if v == "Infinity":
        return math.inf
    if v == "-Infinity":
        return -math.inf
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise FormatError(f"expected a number, got {v!r}", where=where)
    f = float(v)
    return math.nan if math.isnan(f) else f


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _optional(tp: Any) -> Any:
    """X for ``X | None``, else None."""
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


@cache
def _encoder(tp: Any) -> typing.Callable[[Any], Any]:
    """The function that encodes a value of type ``tp``, built once per type (the type
    inspection is the slow part; a program has ~10⁵ values)."""
    inner = _optional(tp)
    if inner is not None:
        enc_inner = _encoder(inner)
        return lambda v: None if v is None else enc_inner(v)
    if tp is NominalGeometry:
        return _encode_nominal
    if dataclasses.is_dataclass(tp):
        return _dataclass_encoder(tp)  # type: ignore[arg-type]
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            item = _encoder(args[0])
            return lambda v: [item(x) for x in v]
        items = tuple(_encoder(a) for a in args)

        def fixed(v: Any) -> list[Any]:
            if len(v) != len(items):
                raise FormatError(f"expected {len(items)} values, got {len(v)}", where="program")
            return [e(x) for e, x in zip(items, v, strict=True)]
        return fixed
    simple: dict[Any, typing.Callable[[Any], Any]] = {float: encode_float, bool: bool, int: int, str: str}
    if tp in simple:
        return simple[tp]
    raise TypeError(f"cannot encode type {tp!r}")  # a contract change not handled here: a bug


def _dataclass_encoder(tp: type) -> typing.Callable[[Any], dict[str, Any]]:
    hints = _hints(tp)
    fields = tuple((f.name, key_of(tp, f.name), _encoder(hints[f.name])) for f in dataclasses.fields(tp)
                   if f.metadata.get("output", True))  # in-memory fields (CellInfo.inputs) stay out

    def encode(value: Any) -> dict[str, Any]:
        out = {key: enc(getattr(value, name)) for name, key, enc in fields}
        if tp is Program:
            out["stats"] = {k: _json.loads(v) for k, v in value.stats}
        return out
    return encode


def _decode(value: Any, tp: Any, where: str) -> Any:
    inner = _optional(tp)
    if inner is not None:
        return None if value is None else _decode(value, inner, where)
    if tp is NominalGeometry:
        return _decode_nominal(value, where)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise FormatError("expected an object", where=where)
        hints = _hints(tp)  # type: ignore[arg-type]
        kwargs = {}
        for f in dataclasses.fields(tp):
            key = key_of(tp, f.name)
            if tp is Program and f.name == "stats" and key in value:
                if not isinstance(value[key], dict):
                    raise FormatError("expected an object", where=f"{where}.stats")
                kwargs["stats"] = tuple(sorted((str(k), _json.dumps(v, sort_keys=True, ensure_ascii=False))
                                               for k, v in value[key].items()))
            elif key in value:
                kwargs[f.name] = _decode(value[key], hints[f.name], f"{where}.{key}")
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise FormatError(f"missing key {key!r}", where=where)
        return tp(**kwargs)  # type: ignore[operator]
    origin = typing.get_origin(tp)
    if origin is tuple:
        if not isinstance(value, list):
            raise FormatError("expected a list", where=where)
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_decode(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise FormatError(f"expected {len(args)} values, got {len(value)}", where=where)
        return tuple(_decode(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if tp is float:
        return decode_float(value, where)
    if tp is bool:
        if not isinstance(value, bool):
            raise FormatError(f"expected true/false, got {value!r}", where=where)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FormatError(f"expected an integer, got {value!r}", where=where)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise FormatError(f"expected a string, got {value!r}", where=where)
        return value
    if isinstance(tp, types.UnionType):  # not used by the contract today
        raise TypeError(f"cannot decode union {tp!r}")
    raise TypeError(f"cannot decode type {tp!r}")


# JSON keys that say the frame of their coordinates (table frame: features and spheres;
# cell frame: the machine, sources and beams); the other keys are the field names
FRAME_KEYS: dict[tuple[type, str], str] = {
    (NominalFeature, "points_mm"): "points_table_mm",
    (NominalFeature, "normals"): "normals_table",
    (NominalSphere, "center_mm"): "center_table_mm",
    (Station, "source_mm"): "source_cell_mm",
    (Beam, "target_mm"): "target_cell_mm",
    (CellInfo, "table_axis_point_mm"): "table_axis_point_cell_mm",
    (CellInfo, "table_axis_direction"): "table_axis_direction_cell",
    (CellInfo, "track_origin_mm"): "track_origin_cell_mm",
    (CellInfo, "track_direction"): "track_direction_cell",
    (CellInfo, "sensor_offset_mm"): "sensor_offset_cell_mm",
}
_SCALAR_NOMINAL_FIELDS = ("diameter_mm", "width_mm", "length_mm", "internal", "arc_deg")


def key_of(tp: Any, name: str) -> str:
    return FRAME_KEYS.get((tp, name), name)


def nominal_key(name: str) -> str:
    """A nominal field's key with its frame (``centre_mm`` → ``centre_table_mm``, ``axis`` →
    ``axis_table``); sizes keep their names."""
    if name in _SCALAR_NOMINAL_FIELDS:
        return name
    return name[:-3] + "_table_mm" if name.endswith("_mm") else name + "_table"


def _encode_nominal(g: NominalGeometry) -> dict[str, Any]:
    out: dict[str, Any] = {"shape": g.shape}
    for k, v in g.fields:
        out[nominal_key(k)] = _plain_nominal_value(v)
    return out


def _plain_nominal_value(v: object) -> Any:
    if isinstance(v, tuple):
        return [_plain_nominal_value(x) for x in v]
    return v if isinstance(v, bool) else encode_float(v)  # type: ignore[arg-type]


def _decode_nominal(value: Any, where: str) -> NominalGeometry:
    from lrplan.model.cell import NOMINAL_TYPES

    if not isinstance(value, dict) or not isinstance(value.get("shape"), str):
        raise FormatError("expected a nominal object with a \"shape\"", where=where)
    cls = NOMINAL_TYPES.get(value["shape"])
    if cls is None:
        raise FormatError(f"unknown nominal shape {value['shape']!r}", where=where)
    by_key = {nominal_key(f.name): f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(value) - set(by_key) - {"shape"})
    if unknown:
        raise FormatError(f"unknown keys {unknown} for a {value['shape']} nominal", where=where)
    items: list[tuple[str, Any]] = []
    for f in dataclasses.fields(cls):
        key = nominal_key(f.name)
        if key not in value or value[key] is None:
            continue
        v = value[key]
        if f.name == "internal":
            items.append((f.name, _decode(v, bool, f"{where}.{key}")))
        elif f.name in _SCALAR_NOMINAL_FIELDS:
            items.append((f.name, _decode(v, float, f"{where}.{key}")))
        elif f.name == "extent_mm":
            items.append((f.name, _decode(v, tuple[tuple[float, float, float], ...], f"{where}.{key}")))
        else:
            items.append((f.name, _decode(v, tuple[float, float, float], f"{where}.{key}")))
    return NominalGeometry(value["shape"], tuple(items))


def to_dict(program: Program, *, exact: bool = False) -> dict[str, Any]:
    """The program as plain JSON values, as :func:`lrplan.assembly.program.for_output` rounds it
    (``exact``: unrounded, as the USD plan layer stores it; see the module docstring for
    NaN and ∞)."""
    body = _encoder(Program)(program if exact else for_output(program))
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "units": dict(UNITS), **body}


def check_references(program: Program, where: str) -> None:
    """Every station's sphere/feature and every unreached item names a defined one."""
    features = {f.name for f in program.features}
    spheres = {s.name for s in program.spheres}
    for st in program.stations:
        for sm in st.spheres:
            if sm.sphere not in spheres:
                raise FormatError(f"station {st.index} measures undefined sphere {sm.sphere!r}", where=where,
                                  hint="define it in 'spheres'")
        for fm in st.features:
            if fm.feature not in features:
                raise FormatError(f"station {st.index} measures undefined feature {fm.feature!r}",
                                  where=where, hint="define it in 'features'")
    for u in program.unreached:
        known = features if u.what == "feature" else spheres if u.what == "sphere" else None
        if known is None:
            raise FormatError(f"unreached item {u.name!r} has kind {u.what!r}", where=where,
                              hint="use 'feature' or 'sphere'")
        if u.name not in known:
            raise FormatError(f"unreached {u.what} {u.name!r} is not defined", where=where)


def from_dict(d: dict[str, Any], where: str = "program") -> Program:
    """Inverse of :func:`to_dict`; raises FormatError naming the key that is wrong."""
    if not isinstance(d, dict):
        raise FormatError("expected a JSON object", where=where)
    if d.get("format") != FORMAT_NAME:
        raise FormatError(f"not an lrplan program (format is {d.get('format')!r})", where=where,
                          hint=f"expected \"format\": \"{FORMAT_NAME}\"")
    if d.get("version") != FORMAT_VERSION:
        raise FormatError(f"unsupported program version {d.get('version')!r}", where=where,
                          hint=f"this lrplan reads version {FORMAT_VERSION}")
    body = {k: v for k, v in d.items() if k not in _HEADER_KEYS}
    known = {key_of(Program, f.name) for f in dataclasses.fields(Program)}
    unknown = sorted(set(body) - known)
    if unknown:
        raise FormatError(f"unknown keys {unknown}", where=where)
    program: Program = _decode(body, Program, where)
    check_references(program, where)
    return program


@cache
def schema() -> dict[str, Any]:
    """The program JSON Schema (draft 2020-12)."""
    text = resources.files("lrplan.schemas").joinpath("program.schema.json").read_text(encoding="utf-8")
    result: dict[str, Any] = _json.loads(text)
    return result


@cache
def _validator() -> Any:
    import jsonschema

    return jsonschema.Draft202012Validator(schema())


def validate(d: dict[str, Any], where: str = "program") -> None:
    """Validate against the JSON Schema; FormatError names the JSON path that fails."""
    validator = _validator()
    if validator.is_valid(d):
        return
    errors = sorted(validator.iter_errors(d), key=lambda e: list(e.absolute_path))
    if errors:
        e = errors[0]
        path = "/".join(str(p) for p in e.absolute_path) or "(root)"
        raise FormatError(f"{path}: {e.message}", where=where,
                          hint=f"{len(errors)} schema error(s); see lrplan/schemas/program.schema.json")


_IDENTITIES: dict[int, tuple[Program, str]] = {}


def run_identity(program: Program, body: dict[str, Any] | None = None) -> str:
    """The run identity every output of one run carries (lrplan.exporters.identity): the
    first 16 hex digits of the SHA-256 of the program's lossless JSON without it, one line.
    The same for equal programs; no time in it. ``body``: ``to_dict(program)`` when the
    caller has it already (the JSON writer), not computed a second time. Held by the rounded
    program (which :func:`for_output` keeps), so the writers of one ``plan -o A -o B`` hash
    it once whichever of the two programs they are given."""
    program = for_output(program)  # the rounding is cached: the same object for both
    hit = _IDENTITIES.get(id(program))
    if hit is not None and hit[0] is program:
        return hit[1]
    if body is None:
        body = to_dict(program)
        _LAST_BODY[:] = [(program, body)]  # the JSON writer after another format: to_dict once a run
    text = _json.dumps(body, ensure_ascii=False, allow_nan=False, separators=(",", ":"))
    # surrogatepass: a name that is not valid Unicode is the writer's clear error, not the hash's
    value = hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:16]
    if len(_IDENTITIES) >= 16:
        _IDENTITIES.clear()
    _IDENTITIES[id(program)] = (program, value)
    return value


#: the last program hashed by :func:`run_identity` (rounded) and its ``to_dict``, never handed out:
#: :func:`dumps` reads it without changing it
_LAST_BODY: list[tuple[Program, dict[str, Any]]] = []


def _body_of(program: Program) -> dict[str, Any]:
    """``to_dict(program)``: the run identity's when it was the last one hashed (read only)."""
    rounded = for_output(program)
    if _LAST_BODY and _LAST_BODY[0][0] is rounded:
        return _LAST_BODY[0][1]
    return to_dict(rounded)


class _NotPlain(Exception):
    """A value :func:`dumps_indented` does not write itself (the standard encoder then does)."""


_ESCAPE = _json.encoder.encode_basestring  # json.dumps's own (C) escaping with ensure_ascii=False
_CONSTANTS = {None: "null", True: "true", False: "false"}


def _float_text(v: float) -> str:
    if v != v or v in (math.inf, -math.inf):
        raise ValueError("Out of range float values are not JSON compliant: " + repr(v))
    return float.__repr__(v)


def _scalar_text(v: Any) -> str | None:
    """A scalar's JSON text as json.dumps writes it; None for a list, tuple or dict."""
    t = type(v)
    if t is float:
        return _float_text(v)
    if t is str:
        return _ESCAPE(v)
    if v is None or v is True or v is False:
        return _CONSTANTS[v]
    if t is int:
        return int.__repr__(v)
    if isinstance(v, list | tuple | dict):
        return None
    if isinstance(v, str):
        return _ESCAPE(v)
    if isinstance(v, int):
        return int.__repr__(v)
    if isinstance(v, float):
        return _float_text(v)
    raise _NotPlain(v)


def _indented(value: Any, out: list[str], step: str, pad: str) -> None:
    """Append a list, tuple or dict as json.dumps(indent=…) writes it, a scalar child inline."""
    inner = pad + step
    if isinstance(value, dict):
        if not value:
            out.append("{}")
            return
        sep = "{" + inner
        for k, v in value.items():
            if type(k) is not str:
                raise _NotPlain(k)
            text = _scalar_text(v)
            if text is None:
                out.append(sep + _ESCAPE(k) + ": ")
                _indented(v, out, step, inner)
            else:
                out.append(sep + _ESCAPE(k) + ": " + text)
            sep = "," + inner
        out.append(pad + "}")
        return
    if not value:
        out.append("[]")
        return
    sep = "[" + inner
    for v in value:
        text = _scalar_text(v)
        if text is None:
            out.append(sep)
            _indented(v, out, step, inner)
        else:
            out.append(sep + text)
        sep = "," + inner
    out.append(pad + "]")


def dumps_indented(body: Any, indent: int | None) -> str:
    """``json.dumps(body, indent=indent, ensure_ascii=False, allow_nan=False)``, the same
    text, about 1.8 × faster on a program (~10⁵ values: the standard encoder's pure-Python
    path with an indent makes a generator per value). Anything but plain JSON values under
    str keys goes to the standard encoder."""
    if type(indent) is int and indent >= 0:
        out: list[str] = []
        try:
            text = _scalar_text(body)
            if text is not None:
                return text
            _indented(body, out, " " * indent, "\n")
        except _NotPlain:
            pass
        else:
            return "".join(out)
    return _json.dumps(body, indent=indent, ensure_ascii=False, allow_nan=False)


def dumps(program: Program, indent: int | None = 1, *, exact: bool = False) -> str:
    if exact:
        return dumps_indented(to_dict(program, exact=True), indent) + "\n"
    body = _body_of(program)
    run = run_identity(program, body)  # the run identity (lrplan.exporters.identity): of to_dict's JSON
    head = {"format": body["format"], "version": body["version"], "run": run}  # after name and version
    return dumps_indented({**head, **{k: v for k, v in body.items() if k not in head}}, indent) + "\n"


def write(program: Program, path: str | os.PathLike[str], *, indent: int | None = 1) -> None:
    """Write the program as JSON, atomically; never over the program's input."""
    text = dumps(program, indent)
    try:
        text.encode("utf-8")
    except UnicodeEncodeError as exc:
        raise FormatError(f"a name is not valid Unicode ({exc.reason} at {text[exc.start:exc.end]!r})",
                          where=str(path), hint="names must be valid Unicode text") from None
    write_text_atomic(path, text, inputs=program_inputs(program))
    log.info("wrote %s (%d stations)", path, program.n_stations)


def read(path: str | os.PathLike[str]) -> Program:
    """Read a program written by :func:`write` (validated against the JSON Schema)."""
    where = str(path)
    try:
        d = _json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError("file not found", where=where) from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"not UTF-8 text ({exc.reason})", where=where) from None
    except _json.JSONDecodeError as exc:
        raise FormatError(f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}",
                          where=where) from None
    if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
        raise FormatError("not an lrplan program", where=where,
                          hint=f"expected a JSON object with \"format\": \"{FORMAT_NAME}\"")
    validate(d, where)
    return from_dict(d, where)


def programs_equal(a: Program, b: Program) -> bool:
    """Equality as written (rounded by :func:`~lrplan.assembly.program.for_output`), NaN equal to NaN."""
    return to_dict(a) == to_dict(b)


register_format(Format("json", (".json",), write, read, "lrplan program, lossless JSON"))
