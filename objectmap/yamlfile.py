"""Reading a user's YAML: see :mod:`objectmap.userfile`, the one loader of
every JSON and YAML file a user can hand in (kept under this name for the
modules that import it from here)."""

from objectmap.userfile import MAX_BYTES, MAX_NODES, load_yaml_file, parse_yaml

__all__ = ["MAX_BYTES", "MAX_NODES", "load_yaml_file", "parse_yaml"]
