"""Reading a user's YAML (config, scenario, sweep file, ``--set`` value) with errors that say where.

Plain ``yaml.safe_load`` with two refusals: a key given twice in one mapping
(YAML's "last one wins" silently drops a setting), and a document whose
aliases expand to more than :data:`MAX_NODES` values (an "alias bomb": a few
lines that every later walk, copy or error message blows up to gigabytes).
"""

from __future__ import annotations

from pathlib import Path

import yaml

#: Values (scalars, list items, mapping entries) a document may expand to; a
#: whole configuration or sweep holds a few hundred.
MAX_NODES = 100_000
#: Bytes a YAML file may have.
MAX_BYTES = 16 << 20


class _Loader(yaml.SafeLoader):
    """SafeLoader that refuses duplicate keys."""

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
    """``text`` parsed; bad YAML, a duplicate key or an alias bomb raises
    ``error`` naming ``source`` (and the line)."""
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f":{mark.line + 1}" if mark is not None else ""
        raise error(f"{source}{where}: not valid YAML: {getattr(exc, 'problem', None) or exc}") from None
    if _expanded_size(data, MAX_NODES) > MAX_NODES:
        raise error(f"{source}: its aliases expand to more than {MAX_NODES:,} values; refusing it (an alias bomb?)")
    return data


def load_yaml_file(path: str | Path, error: type[Exception], what: str) -> object:
    """Parse the YAML file at ``path`` (see :func:`parse_yaml`); an unreadable
    file raises ``error`` naming the file and ``what`` it was meant to be."""
    path = Path(path)
    try:
        if not path.is_file() and path.exists():
            raise error(f"{path}: not a regular file; expected the {what} as a YAML file")
        if path.exists() and path.stat().st_size > MAX_BYTES:
            raise error(f"{path}: {path.stat().st_size:,} bytes; a {what} is at most {MAX_BYTES:,}")
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: byte {exc.start}: not UTF-8 text; expected the {what} as a YAML file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {getattr(exc, 'strerror', None) or exc}") from None
    return parse_yaml(text, str(path), error)
