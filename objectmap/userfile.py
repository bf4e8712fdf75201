"""The one loader for every JSON and YAML file a user can hand in.

Config, ``--set`` values, scenarios, sweep files, ``run.json``,
``categories.json`` and the other files of a run folder: each is read here,
with the same refusals, so that no file of any size or shape ends in a
traceback (``RecursionError``, ``MemoryError``) or in a value of the wrong
type deep in a stage:

- **Size.** A file is read up to its bound and refused beyond it (a FIFO or a
  file that grows while read included): :data:`MAX_BYTES` (JSON) or
  :data:`MAX_YAML_BYTES` (YAML, which parses a thousand times slower) unless
  the caller gives its own.
- **Depth.** Nesting deeper than :data:`MAX_DEPTH` is refused before any
  recursive code walks it (the YAML composer is recursive; so are pydantic,
  ``copy.deepcopy`` and ``repr``).
- **Expansion.** YAML aliases that expand to more than :data:`MAX_NODES`
  values (an "alias bomb") are refused, and a key given twice in one mapping.
- **Types.** :func:`check` compares the data with a small schema (plain
  Python types, dicts of them, :class:`ListOf`, :class:`MapOf`) and names the
  field that is wrong; JSON's ``Infinity``/``NaN`` fail a float.

Every refusal raises the caller's error type with a message that starts with
the file (and line, for YAML syntax) and names the field.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

#: Values (scalars, list items, mapping entries) a YAML document may expand to;
#: a whole configuration or sweep holds a few hundred.
MAX_NODES = 100_000
#: Bytes a file may have unless its reader says otherwise.
MAX_BYTES = 16 << 20
#: Bytes a YAML file may have unless its reader says otherwise. PyYAML's
#: parser reads about 1 MB a second, so 16 MB would hold a command for 16 s;
#: the largest configuration, scenario or sweep file is a few kB.
MAX_YAML_BYTES = 1 << 20
#: Levels of nesting; the deepest file we write (categories.json) has six.
MAX_DEPTH = 32


# ------------------------------------------------------------------- reading
def read_bounded(path: str | Path, error: type[Exception], what: str, max_bytes: int = MAX_BYTES) -> bytes:
    """The bytes of the regular file ``path``, refused beyond ``max_bytes``."""
    path = Path(path)
    try:
        if path.is_dir():
            raise error(f"{path}: is a folder; expected the {what} as a file")
        if path.exists() and not path.is_file():
            raise error(f"{path}: not a regular file; expected the {what} as a file")
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size > max_bytes:
                raise error(f"{path}: {size:,} bytes; a {what} is at most {max_bytes:,} (is it the right file?)")
            data = fh.read(max_bytes + 1)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise error(f"{path}: more than {max_bytes:,} bytes; a {what} is at most that")
    return data


def _text(data: bytes, source: str, error: type[Exception], what: str) -> str:
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{source}: byte {exc.start}: not UTF-8 text; expected the {what}") from None


def _too_deep(data: object, limit: int) -> str | None:
    """The path of the first value nested deeper than ``limit`` (None if none is)."""
    stack: list[tuple[object, int, str]] = [(data, 0, "")]
    while stack:
        item, depth, where = stack.pop()
        if isinstance(item, (dict, list)):
            if depth >= limit:
                return where or "(top level)"
            pairs = item.items() if isinstance(item, dict) else enumerate(item)
            for k, v in pairs:
                stack.append((v, depth + 1, f"{where}.{k}" if isinstance(item, dict) else f"{where}[{k}]"))
    return None


def _check_depth(data: object, source: str, error: type[Exception]) -> None:
    where = _too_deep(data, MAX_DEPTH)
    if where is not None:
        raise error(f"{source}: {where.lstrip('.')}: nested more than {MAX_DEPTH} levels deep; refusing it")


# ----------------------------------------------------------------------- JSON
def parse_json(text: str, source: str, error: type[Exception], object_hook: Any = None) -> object:
    """``text`` as strict JSON: no ``NaN``/``Infinity`` (Python's extension),
    bounded depth; anything else raises ``error`` naming ``source``.
    ``object_hook`` (as :func:`json.loads` takes it) may turn each object into
    something smaller as soon as it is parsed."""

    def no_constant(name: str):
        raise ValueError(f"{name} is not JSON (a number must be finite)")

    try:
        data = json.loads(text, parse_constant=no_constant, object_hook=object_hook)
    except json.JSONDecodeError as exc:
        raise error(f"{source}: line {exc.lineno}: not valid JSON: {exc.msg}") from None
    except ValueError as exc:  # parse_constant, or an integer of more digits than Python converts
        raise error(f"{source}: not valid JSON: {exc}") from None
    except RecursionError:
        raise error(f"{source}: nested more than {MAX_DEPTH} levels deep; refusing it") from None
    _check_depth(data, source, error)
    return data


def load_json_file(path: str | Path, error: type[Exception], what: str, *, schema: Any = None,
                   max_bytes: int = MAX_BYTES, object_hook: Any = None) -> object:
    """The JSON file at ``path``, bounded (see the module) and checked against ``schema`` when given."""
    # The bytes are a temporary: they are freed once decoded, before parsing starts.
    data = parse_json(_text(read_bounded(path, error, what, max_bytes), str(path), error, f"{what} as JSON"),
                      str(path), error, object_hook)
    if schema is not None:
        check(data, schema, str(path), error)
    return data


# ----------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys and deep nesting."""

    _depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(
                    None, None, f"nested more than {MAX_DEPTH} levels deep; refusing it", mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                    seen.setdefault(key, key_node.start_mark.line + 1)
                except TypeError:
                    continue  # an unhashable key; the constructor reports it
                if first is not None:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} given twice (first on line {first})", key_node.start_mark)
        return super().construct_mapping(node, deep=deep)


def _expanded_size(data: object, limit: int) -> int:
    """How many values ``data`` holds when every alias is expanded, counting up to ``limit`` + 1."""
    count = 0
    stack = [data]
    while stack and count <= limit:
        item = stack.pop()
        count += 1
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, (list, tuple)):
            stack.extend(item)
    return count


def parse_yaml(text: str, source: str, error: type[Exception]) -> object:
    """``text`` parsed; bad YAML, a duplicate key, deep nesting or an alias
    bomb raises ``error`` naming ``source`` (and the line)."""
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise error(f"{source}{where}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    except RecursionError:  # a recursive alias the constructor follows (the composer's depth is bounded above)
        raise error(f"{source}: nested more than {MAX_DEPTH} levels deep; refusing it") from None
    if _expanded_size(data, MAX_NODES) > MAX_NODES:
        raise error(f"{source}: its aliases expand to more than {MAX_NODES:,} values; refusing it (an alias bomb?)")
    _check_depth(data, source, error)
    return data


def load_yaml_file(path: str | Path, error: type[Exception], what: str, *, schema: Any = None,
                   max_bytes: int = MAX_YAML_BYTES) -> object:
    """Parse the YAML file at ``path`` (see :func:`parse_yaml`); an unreadable
    file raises ``error`` naming the file and ``what`` it was meant to be."""
    path = Path(path)
    data = parse_yaml(_text(read_bounded(path, error, what, max_bytes), str(path), error, f"{what} as a YAML file"),
                      str(path), error)
    if schema is not None:
        check(data, schema, str(path), error)
    return data


# --------------------------------------------------------------------- schema
@dataclass(frozen=True)
class ListOf:
    """A list whose every item matches ``item``."""

    item: Any


@dataclass(frozen=True)
class MapOf:
    """An object whose every value matches ``value`` (keys are any text)."""

    value: Any


@dataclass(frozen=True)
class Required:
    """A key of a dict schema that must be present."""

    schema: Any


_NAMES = {str: "text", int: "an integer", float: "a finite number", bool: "true or false", dict: "an object",
          list: "a list", type(None): "null"}


def _expected(schema: Any) -> str:
    if isinstance(schema, Required):
        return _expected(schema.schema)
    if isinstance(schema, tuple):
        return " or ".join(_expected(s) for s in schema)
    if isinstance(schema, (ListOf,)):
        return "a list"
    if isinstance(schema, (dict, MapOf)):
        return "an object"
    if schema is None:
        return "null"
    return _NAMES.get(schema, getattr(schema, "__name__", str(schema)))


def _matches(value: Any, kind: Any) -> bool:
    if kind is None or kind is type(None):
        return value is None
    if kind is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if kind is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if isinstance(kind, (dict, MapOf)):
        return isinstance(value, dict)
    if isinstance(kind, ListOf):
        return isinstance(value, list)
    return isinstance(value, kind)


def _got(value: Any) -> str:
    if isinstance(value, (dict, list)):
        return f"{'an object' if isinstance(value, dict) else 'a list'} of {len(value)}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def check(data: Any, schema: Any, source: str, error: type[Exception], where: str = "") -> None:
    """Raise ``error`` naming ``source`` and the field unless ``data`` matches ``schema``.

    A schema is a type (``float`` means a finite number, ``int`` excludes
    booleans), a tuple of alternatives (``None`` for null), a dict of keys
    (only those wrapped in :class:`Required` must be present; keys the schema
    does not name are left alone), :class:`ListOf` or :class:`MapOf`."""
    stack = [(data, schema, where)]
    while stack:
        value, kind, at = stack.pop()
        if isinstance(kind, Required):
            kind = kind.schema
        options = kind if isinstance(kind, tuple) else (kind,)
        match = next((k for k in options if _matches(value, k)), _NO)
        if match is _NO:
            field = at.lstrip(".") or "(top level)"
            raise error(f"{source}: {field}: expected {_expected(kind)}, got {_got(value)}")
        if isinstance(match, dict):
            for key, sub in match.items():
                if key in value:
                    stack.append((value[key], sub, f"{at}.{key}"))
                elif isinstance(sub, Required):
                    raise error(f"{source}: {(at.lstrip('.') + '.' if at else '')}{key}: missing")
        elif isinstance(match, MapOf):
            stack.extend((v, match.value, f"{at}.{k}") for k, v in value.items())
        elif isinstance(match, ListOf):
            stack.extend((v, match.item, f"{at}[{i}]") for i, v in enumerate(value))


_NO = object()


def _wants_number(annotation: Any) -> bool:
    """Whether a pydantic field's type takes numbers and not booleans (``float``, ``int | None`` ...)."""
    import typing

    args = typing.get_args(annotation) if typing.get_origin(annotation) in (typing.Union, _UnionType) else ()
    kinds = [a for a in args if a is not type(None)] if args else [annotation]
    return bool(kinds) and all(k in (int, float) for k in kinds)


try:
    from types import UnionType as _UnionType
except ImportError:  # Python < 3.10
    _UnionType = type(None)


def refuse_bools_for_numbers(tree: Any, model: Any, source: str, error: type[Exception]) -> None:
    """Raise ``error`` where ``tree`` gives true/false to a number field of the
    pydantic ``model`` (pydantic would take ``true`` as 1.0: a ``--set
    slam.x=true`` meant for a switch must not become a distance)."""
    stack = [(tree, model, "")]
    while stack:
        node, cls, at = stack.pop()
        if not isinstance(node, dict):
            continue
        for key, value in node.items():
            field = cls.model_fields.get(key) if isinstance(key, str) else None
            if field is None:
                continue
            ann = field.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                stack.append((value, ann, f"{at}{key}."))
            elif isinstance(value, bool) and _wants_number(ann):
                raise error(f"{source}: {at}{key}: expected a number, got {value!r} (true/false is not a number)")
