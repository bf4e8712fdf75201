"""The file layout: where a file writes each key (the user's sections, or ``experimental:``)."""

from __future__ import annotations

import difflib
from functools import cache
from typing import Any

from pydantic import BaseModel

from objectmap.config.sections import EXPERIMENTAL, ConfigSchema, _Section


def _section_of(field) -> type[_Section] | None:
    kind = field.annotation
    return kind if isinstance(kind, type) and issubclass(kind, _Section) else None


def _is_experimental(field) -> bool:
    extra = field.json_schema_extra
    return isinstance(extra, dict) and extra.get(EXPERIMENTAL) is True


def _walk(model: type[_Section], prefix: str = "", inside: bool = False):
    """(dotted path, field, experimental) for every field, sections before their keys, in schema order."""
    for name, field in model.model_fields.items():
        path, exp = f"{prefix}{name}", inside or _is_experimental(field)
        yield path, field, exp
        section = _section_of(field)
        if section is not None:
            yield from _walk(section, path + ".", exp)


@cache
def experimental_roots() -> tuple[str, ...]:
    """Paths of the fields and sections marked experimental (not the keys inside such a section)."""
    return tuple(path for path, field, _ in _walk(ConfigSchema) if _is_experimental(field))


@cache
def user_keys() -> tuple[str, ...]:
    """Every key as a file writes it, in schema order: the user's, then the experimental ones."""
    leaves = [(path, exp) for path, field, exp in _walk(ConfigSchema) if _section_of(field) is None]
    return tuple(p for p, exp in leaves if not exp) + tuple(f"{EXPERIMENTAL}.{p}" for p, exp in leaves if exp)


@cache
def key(path: str) -> str:
    """The key as a file writes it, for a dotted path of the loaded :class:`~objectmap.config.Config` (in messages)."""
    parts = path.split(".")
    roots = set(experimental_roots())
    if any(".".join(parts[:n]) in roots for n in range(1, len(parts) + 1)):
        return f"{EXPERIMENTAL}.{path}"
    return path


def closest_keys(written: str, n: int = 3) -> list[str]:
    """The valid keys nearest to ``written`` (a dotted key as a file writes it): by the whole path, then by its last part."""
    keys = user_keys()
    near = difflib.get_close_matches(written, keys, n=n, cutoff=0.75)
    names = difflib.get_close_matches(written.rpartition(".")[2], {k.rpartition(".")[2] for k in keys}, n=n, cutoff=0.75)
    near += [k for k in keys if k.rpartition(".")[2] in names and k not in near]
    near.sort(key=lambda k: -difflib.SequenceMatcher(None, written, k).ratio())
    return near[:n]


def _unknown(written: str) -> str:
    near = closest_keys(written)
    return f"{written}: unknown key" + (f"; did you mean {', '.join(near)}?" if near else "")


def _set_path(tree: dict, path: str, value: Any) -> None:
    *parents, leaf = path.split(".")
    node = tree
    for part in parents:
        node = node.setdefault(part, {})
    node[leaf] = value


def _pruned(tree: dict) -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            v = _pruned(v)
            if not v:
                continue
        out[k] = v
    return out


def _as_tree(value: Any) -> Any:
    return value.model_dump() if isinstance(value, BaseModel) else value


def from_layout(data: dict, migrate: bool = False) -> dict:
    """The file layout (the user's sections plus ``experimental``) as the nested sections of :class:`~objectmap.config.Config`.

    An experimental key written in the user's sections is refused with where it
    moved, unless ``migrate`` (a run folder's ``config.yaml`` written before the
    ``experimental`` section existed): then it is moved there."""
    data = dict(data)
    extra = data.pop(EXPERIMENTAL, None)
    problems: list[str] = []
    found: list[tuple[str, Any]] = []

    def user_side(node: dict, model: type[_Section], prefix: str) -> dict:
        node = dict(node)
        for name in list(node):
            field = model.model_fields.get(name) if isinstance(name, str) else None
            if field is None:
                continue  # unknown: the schema reports it, with the closest keys
            path = prefix + name
            if _is_experimental(field):
                if migrate:
                    found.append((path, node.pop(name)))
                else:
                    problems.append(f"{path}: moved to {EXPERIMENTAL}.{path}")
            elif _section_of(field) is not None and isinstance(node[name], dict):
                node[name] = user_side(node[name], _section_of(field), path + ".")
        return node

    def experimental_side(node: Any, model: type[_Section], prefix: str) -> None:
        if not isinstance(node, dict):
            problems.append(f"{EXPERIMENTAL}.{prefix.rstrip('.')}: expected a mapping of keys, got {type(node).__name__}"
                            if prefix else f"{EXPERIMENTAL}: expected a mapping of sections, got {type(node).__name__}")
            return
        for name, value in node.items():
            path = f"{prefix}{name}"
            field = model.model_fields.get(name) if isinstance(name, str) else None
            if field is None:
                problems.append(_unknown(f"{EXPERIMENTAL}.{path}"))
            elif _is_experimental(field):
                found.append((path, value))
            elif _section_of(field) is not None:
                experimental_side(value, _section_of(field), path + ".")
            else:
                problems.append(f"{EXPERIMENTAL}.{path}: not an experimental key; write it as {path}")

    data = user_side(data, ConfigSchema, "")
    if extra is not None:
        experimental_side(extra, ConfigSchema, "")
    if problems:
        raise ValueError("\n".join(problems))
    for path, value in found:
        *parents, leaf = path.split(".")
        node = data
        for part in parents:  # a section written as a value is the schema's to report; its experimental keys wait
            child = _as_tree(node.get(part, {}))
            if not isinstance(child, dict):
                break
            node[part] = child = dict(child)
            node = child
        else:
            old = _as_tree(node.get(leaf))
            node[leaf] = {**old, **value} if isinstance(old, dict) and isinstance(value, dict) else value
    return data

