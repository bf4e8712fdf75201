"""Loading: a YAML file and ``--set`` overrides, validated, every problem one line naming the file and key."""

from __future__ import annotations

import copy
import reprlib
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from objectmap.config.layout import _unknown, key
from objectmap.config.model import Config
from objectmap.config.sections import EXPERIMENTAL
from objectmap.errors import InputError
from objectmap.userfile import load_yaml_file, parse_yaml, refuse_bools_for_numbers


class ConfigError(InputError, ValueError):
    """A configuration file or override is invalid."""

def _describe(err: dict) -> str:
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "literal_error":
        return f"expected one of {ctx.get('expected', '')}"
    for bound, word in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
        if bound in ctx:
            return f"{err.get('msg', '')} (allowed: {word} {ctx[bound]})"
    return err.get("msg", kind)


_SHOW = reprlib.Repr()
_SHOW.maxlevel, _SHOW.maxlist, _SHOW.maxstring, _SHOW.maxother = 2, 4, 60, 60

_MAX_REPORTED = 20


def _short(item: str, limit: int = 80) -> str:
    return item if len(item) <= limit else item[: limit - 3] + "..."


def _format_errors(source: str, exc: ValidationError, overrides: list[tuple[str, str]] = ()) -> str:
    """One line per problem; a value is shown cut short (never expanded: an
    alias bomb's repr alone is gigabytes), and a problem with a key that a
    ``--set`` gave names that ``--set``."""
    lines = []
    errors = exc.errors()
    ours = exc.title == Config.__name__  # other schemas (a sweep spec) have their own keys
    for err in errors[:_MAX_REPORTED]:
        loc = [str(p) for p in err.get("loc", ())]
        got = err.get("input")
        shown = "" if isinstance(got, dict) else f", got {_SHOW.repr(got)}"
        if not loc:  # the layout or a check across keys: one problem a line, each naming its --set
            for msg in str(err.get("msg", "")).removeprefix("Value error, ").splitlines():
                named = [f"--set {_short(item)}" for item, dotted in overrides if _names(msg, dotted)
                         or _within(msg.partition(":")[0], dotted)]
                lines.append(f"{', '.join(named) or source}: {msg}")
            continue
        written = key(".".join(loc)) if ours else ".".join(loc)
        where = source
        for item, dotted in overrides:
            parts, mine = dotted.split("."), written.split(".")
            if parts[: len(mine)] == mine or mine[: len(parts)] == parts:
                where = f"--set {_short(item)}"
        if err.get("type") == "extra_forbidden" and ours:
            lines.append(f"{where}: {_unknown(written)}")
        else:
            lines.append(f"{where}: {written}: {_describe(err)}{shown}")
    if len(errors) > _MAX_REPORTED:
        lines.append(f"{source}: ... and {len(errors) - _MAX_REPORTED} more problems")
    return "\n".join(lines)


def _names(msg: str, dotted: str) -> bool:
    """Whether a message names the key ``dotted`` (not merely one that starts with it)."""
    at = msg.find(dotted)
    while at >= 0:
        end = at + len(dotted)
        if (at == 0 or not (msg[at - 1].isalnum() or msg[at - 1] in "._")) and (
                end == len(msg) or not (msg[end].isalnum() or msg[end] == "_")):
            return True
        at = msg.find(dotted, at + 1)
    return False


def _within(head: str, dotted: str) -> bool:
    """Whether a layout problem about key (or section) ``head`` concerns the key ``dotted``."""
    mine, theirs = head.split("."), dotted.split(".")
    return " " not in head and (theirs[: len(mine)] == mine or mine[: len(theirs)] == theirs)


def _parse_value(text: str, source: str) -> Any:
    """An override value is read as YAML so numbers, booleans and null work;
    text that is not YAML stays a string (the schema then says what it wanted)."""
    try:
        list(yaml.parse(text, Loader=yaml.SafeLoader))  # syntax only: the parser does not recurse
    except yaml.YAMLError:
        return text
    return parse_yaml(text, source, ConfigError)


def _set_dotted(tree: dict, dotted: str, value: Any, source: str) -> None:
    parts = dotted.split(".")
    node = tree
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {dotted}: '{part}' is a value, not a section")
        node = child
    node[parts[-1]] = value


def _override_keys(overrides) -> list[tuple[str, str]]:
    """(the --set as given, its dotted key) for each override, checked for shape."""
    out = []
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key = item.partition("=")[0].strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key; expected section.key=value")
        if any(not part.strip() for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: key {key!r} has an empty part; expected section.key=value")
        out.append((item, key))
    return out


def parse_overrides(overrides: list[str] | tuple[str, ...]) -> dict:
    tree: dict = {}
    for item, key in _override_keys(overrides):
        where = f"--set {_short(item)}"
        _set_dotted(tree, key, _parse_value(item.partition("=")[2], where), where)
    return tree


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def read_yaml(path: str | Path) -> dict:
    path = Path(path)
    data = load_yaml_file(path, ConfigError, "configuration")
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level, got {type(data).__name__}")
    return data


def validate(tree: dict, source: str = "config", overrides: list[tuple[str, str]] = (), *,
             migrate: bool = False) -> Config:
    """A tree in the file layout as a :class:`Config`; ``migrate``: see :func:`from_layout`."""
    # The experimental section has the sections' own layout: it is checked against the same model.
    refuse_bools_for_numbers({k: v for k, v in tree.items() if k != EXPERIMENTAL}, Config, source, ConfigError)
    if isinstance(tree.get(EXPERIMENTAL), dict):
        refuse_bools_for_numbers(tree[EXPERIMENTAL], Config, f"{source}: {EXPERIMENTAL}", ConfigError)
    try:
        return Config.model_validate(tree, context={"migrate": migrate})
    except ValidationError as exc:
        raise ConfigError(_format_errors(source, exc, overrides)) from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (), *,
                migrate: bool = False) -> Config:
    """Load a YAML config (or the defaults) and apply ``section.key=value`` overrides.

    ``migrate``: an experimental key written where it was before the
    ``experimental`` section existed is moved there, not refused (for reading
    the ``config.yaml`` of an old run folder)."""
    return ConfigLoader(path, migrate=migrate)(overrides)


class ConfigLoader:
    """:func:`load_config` of one file under many lists of overrides: the file
    is read and checked once and each distinct override's value parsed once
    (a sweep validates up to 10^6 configurations, and parsing the values as
    YAML was most of the time)."""

    def __init__(self, path: str | Path | None = None, *, migrate: bool = False) -> None:
        self._tree = read_yaml(path) if path is not None else {}
        self._source = str(path) if path is not None else "defaults"
        self._migrate = migrate
        self._values: dict[str, Any] = {}  # override text -> its parsed value
        # report file errors against the file, before overrides mix in
        self._plain = validate(self._tree, self._source, migrate=migrate)

    def __call__(self, overrides: list[str] | tuple[str, ...] = ()) -> Config:
        if not overrides:
            return self._plain
        keys = _override_keys(overrides)
        tree: dict = {}
        for item, dotted in keys:  # as parse_overrides, each value parsed once
            where = f"--set {_short(item)}"
            if item not in self._values:
                self._values[item] = _parse_value(item.partition("=")[2], where)
            _set_dotted(tree, dotted, copy.deepcopy(self._values[item]), where)
        return validate(_merge(self._tree, tree), f"{self._source} + --set", keys, migrate=self._migrate)

