"""Loading a YAML cell file and its errors: the safe loader that keeps every node's line,
the value checks (NaN, huge numbers, non-text keys), the JSON Schema check with messages
that name file:line and key, and putting a file:line on validate_cell's errors.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from lrplan.errors import FormatError, Item
from lrplan.files.io import read_text
from lrplan.model.cell import (
    CellError,
)

#: Nodes visited (aliases expanded) before a document is refused as too large.
MAX_NODES = 2_000_000

Path_ = tuple[str | int, ...]

# YAML 1.1 wants a '.' in a float; also accept 1e3 and 1.5e3 as numbers.
_EXP_FLOAT = re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")


# libyaml's parser when present (15× faster); both build only plain Python values
_SafeBase: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _Loader(_SafeBase):
    """Safe loader (no Python objects) that also reads 1e3 as a float."""


_Loader.add_implicit_resolver("tag:yaml.org,2002:float", _EXP_FLOAT, list("-+0123456789"))

#: Digits an integer may have: far above any cell value, far below Python's int-parsing
#: limit (4300 digits), so a pasted number of thousands of digits is a user error.
MAX_INT_DIGITS = 100


@dataclass(frozen=True)
class _HugeInt:
    """An integer too long to parse, kept so that the value check can name its key."""

    digits: int

    def __repr__(self) -> str:
        return f"<an integer of {self.digits} digits>"


def _construct_int(loader: Any, node: yaml.ScalarNode) -> Any:
    digits = sum(ch.isalnum() for ch in str(node.value))
    if digits > MAX_INT_DIGITS:
        return _HugeInt(digits)
    return yaml.constructor.SafeConstructor.construct_yaml_int(loader, node)


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)


def _fmt_path(path: Path_) -> str:
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += f".{p}" if out else str(p)
    return out or "(top level)"


@dataclass
class _Doc:
    """A loaded YAML document with the line (1-based) of every key and list item."""

    file: str
    data: Any
    lines: dict[Path_, int] = field(default_factory=dict)

    def line(self, path: Path_) -> int:
        p = tuple(path)
        while p:
            if p in self.lines:
                return self.lines[p]
            p = p[:-1]
        return self.lines.get((), 1)

    def at(self, *path: str | int) -> str:
        return f"{self.file}:{self.line(path)}: {_fmt_path(path)}"


def _index_nodes(root: yaml.Node, file: str) -> dict[Path_, int]:
    """Line of every mapping key / sequence item; refuses duplicate keys and recursive aliases."""
    lines: dict[Path_, int] = {(): root.start_mark.line + 1}
    visits = 0
    on_path: set[int] = set()

    def walk(node: yaml.Node, path: Path_, weak: bool) -> None:
        nonlocal visits
        visits += 1
        if visits > MAX_NODES:
            raise FormatError(f"is too large (more than {MAX_NODES} nodes, aliases expanded)",
                              where=file, hint="put long feature lists in a CSV file")
        if isinstance(node, yaml.ScalarNode):
            return
        if id(node) in on_path:
            raise FormatError("contains a recursive alias", where=f"{file}:{node.start_mark.line + 1}")
        on_path.add(id(node))
        if isinstance(node, yaml.MappingNode):
            seen: dict[str, int] = {}
            merges = []
            for key, value in node.value:
                if key.tag == "tag:yaml.org,2002:merge":
                    merges.append(value)
                    continue
                kline = key.start_mark.line + 1
                if isinstance(key, yaml.ScalarNode):
                    k = key.value
                    if k in seen:
                        raise FormatError(
                            f"duplicate key {k!r} (first on line {seen[k]})",
                            where=f"{file}:{kline}: {_fmt_path(path + (k,))}",
                            hint="each key may appear once in a mapping")
                    seen[k] = kline
                    sub = path + (k,)
                    if weak:
                        lines.setdefault(sub, kline)
                    else:
                        lines[sub] = kline
                    walk(value, sub, weak)
                else:
                    walk(key, path, True)
                    walk(value, path, True)
            for m in merges:  # merged keys: own keys win
                for item in (m.value if isinstance(m, yaml.SequenceNode) else [m]):
                    walk(item, path, True)
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                sub = path + (i,)
                if weak:
                    lines.setdefault(sub, item.start_mark.line + 1)
                else:
                    lines[sub] = item.start_mark.line + 1
                walk(item, sub, weak)
        on_path.discard(id(node))

    walk(root, (), False)
    return lines


def load_yaml(path: str | os.PathLike[str], text: str | None = None) -> _Doc:
    """Safely load one YAML document, keeping line numbers; FormatError on bad YAML."""
    p = Path(path)
    file = str(p)
    if text is None:
        text = read_text(p)
    loader: _Loader | None = None
    try:
        loader = _Loader(text)
        node = loader.get_single_node()
        if node is None:
            raise FormatError("is empty", where=file, hint="see docs for the cell file layout")
        lines = _index_nodes(node, file)
        data = loader.construct_document(node)
    except yaml.reader.ReaderError as exc:
        pos = getattr(exc, "position", None)
        line = f":{text.count(chr(10), 0, pos) + 1}" if isinstance(pos, int) else ""
        raise FormatError(f"is not valid YAML: {getattr(exc, 'reason', 'unacceptable character')}",
                          where=f"{file}{line}") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line_no = f":{mark.line + 1}" if mark is not None else ""
        what = exc.problem or exc.context or "syntax error"
        raise FormatError(f"is not valid YAML: {what}", where=f"{file}{line_no}") from None
    except yaml.YAMLError as exc:
        raise FormatError(f"is not valid YAML: {exc}", where=file) from None
    except RecursionError:
        raise FormatError("is nested too deeply", where=file) from None
    finally:
        if loader is not None:
            loader.dispose()
    _check_values(data, _Doc(file, data, lines))
    return _Doc(file, data, lines)


def _check_values(data: Any, doc: _Doc) -> None:
    """Refuse NaN, infinities, magnitudes above 1e300 and non-text keys, naming the key."""
    stack: list[tuple[Path_, Any]] = [((), data)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, bool):
            continue
        if isinstance(value, _HugeInt):
            raise FormatError(f"an integer of {value.digits} digits is too large", where=doc.at(*path))
        if isinstance(value, float) and not math.isfinite(value):
            raise FormatError(f"{value!r} is not a finite number", where=doc.at(*path))
        if isinstance(value, int | float) and abs(value) > 1e300:  # no overflow after unit scaling
            size = (f"{value:.3g}" if isinstance(value, float)
                    else f"an integer of {len(str(abs(value)))} digits")
            raise FormatError(f"{size} is too large", where=doc.at(*path))
        if isinstance(value, dict):
            for k in value:
                if not isinstance(k, str):
                    line = doc.line(path + (str(k),))
                    raise FormatError(f"the key {k!r} is not a name",
                                      where=f"{doc.file}:{line}: {_fmt_path(path)}",
                                      hint="keys are words such as n_s or turntable; quote it if "
                                           "it is meant as text")
            stack.extend((path + (k,), v) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((path + (i,), v) for i, v in enumerate(value))


@functools.lru_cache(maxsize=1)
def cell_schema() -> dict[str, Any]:
    """The cell file's JSON Schema (draft 2020-12)."""
    text = resources.files("lrplan.schemas").joinpath("cell.schema.json").read_text(encoding="utf-8")
    schema: dict[str, Any] = json.loads(text)
    return schema


@functools.lru_cache(maxsize=4)
def _validator(definition: str | None) -> Any:
    import jsonschema

    schema = cell_schema()
    if definition is not None:
        schema = {"$schema": schema["$schema"], "$defs": schema["$defs"],
                  "$ref": f"#/$defs/{definition}"}
    return jsonschema.Draft202012Validator(schema)


def _short(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def _describe(err: Any) -> tuple[Path_, str, str | None]:
    """(path, message, hint) of one jsonschema error, pointing at the offending key."""
    path: Path_ = tuple(err.absolute_path)
    if err.validator == "additionalProperties" and isinstance(err.instance, dict):
        props = err.schema.get("properties", {})
        pats = err.schema.get("patternProperties", {})
        extras = [k for k in err.instance
                  if k not in props and not any(re.search(pt, str(k)) for pt in pats)]
        if extras:
            key = extras[0]
            close = difflib.get_close_matches(str(key), list(props), n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"known keys: {', '.join(props)}"
            return path + (str(key),), f"unknown key {key!r}", hint
    if err.validator == "type" and isinstance(err.instance, dict | list):
        kind = "a mapping" if isinstance(err.instance, dict) else "a list"
        want = err.validator_value
        want = " or ".join(want) if isinstance(want, list) else want
        return path, f"is {kind}, expected {want}", None
    if err.validator == "pattern":  # only names have a pattern
        return path, f"{_short(repr(err.instance), 60)} contains a control character", None
    if err.validator == "enum":
        return path, f"{_short(repr(err.instance), 60)} is not one of " \
                     f"{', '.join(map(str, err.validator_value))}", None
    return path, _short(err.message), None


def _schema_check(doc: _Doc, definition: str | None = None) -> None:
    errors = list(_validator(definition).iter_errors(doc.data))
    if not errors:
        return
    # by line; on one line a misspelt key first, it usually explains the rest
    described = sorted((_describe(e) for e in errors),
                       key=lambda d: (doc.line(d[0]), not d[1].startswith("unknown key"), _fmt_path(d[0])))
    path, msg, hint = described[0]
    rest = [f"{doc.at(*p)}: {m}" for p, m, _ in described[1:10]]
    if rest:
        more = len(described) - 1 - len(rest)
        msg += "\nalso:\n  " + "\n  ".join(rest) + (f"\n  … and {more} more" if more else "")
    raise FormatError(msg, where=doc.at(*path), hint=hint)


@dataclass
class _Located:
    """Where each named item came from, to put a line on validate_cell's errors."""

    features: dict[str, list[str]] = field(default_factory=dict)
    spheres: dict[str, list[str]] = field(default_factory=dict)
    meshes: dict[str, str] = field(default_factory=dict)


#: The YAML keys of validate_cell's settings labels that are not the YAML path itself.
_YAML_KEYS: dict[str, Path_] = {
    "turntable.theta range": ("turntable", "theta_range_deg"),
    "track.z range": ("track", "z_range_mm"),
    "sensor range": ("sensor", "range_mm"),
    "sensor azimuth limits": ("sensor", "azimuth_deg"),
    "sensor elevation limits": ("sensor", "elevation_deg"),
}


def _item_location(item: Item, doc: _Doc, located: _Located) -> str | None:
    """file:line of a validate_cell item (a setting, or a feature/sphere/mesh by name or index)."""
    if item.kind == "key":
        name = str(item.name)
        key = _YAML_KEYS.get(name) or tuple(name.split("."))
        if key in (("spheres",), ("features",)) and key not in doc.lines:
            key = (f"{key[0]}_file",)  # the items came from a file only
        return f"{doc.file}:{doc.line(key)}" if key and all(key) else None
    if item.kind == "mesh":
        return located.meshes.get(str(item.name))
    if item.kind not in ("feature", "tooling sphere"):
        return None
    if isinstance(item.name, int):
        key_of = "features" if item.kind == "feature" else "spheres"
        return f"{doc.file}:{doc.line((key_of, item.name))}"
    locs = (located.features if item.kind == "feature" else located.spheres).get(item.name, [])
    return locs[min(item.occurrence, len(locs) - 1)] if locs else None


def _relocate(exc: CellError, doc: _Doc, located: _Located) -> CellError:
    """Put the file:line of the offending item (data on the error) on a validate_cell error."""
    if exc.item is None:
        return exc
    loc = _item_location(exc.item, doc, located)
    if loc is None:
        return exc
    return CellError(exc.message, where=f"{loc}: {exc.item}", hint=exc.hint, item=exc.item)
