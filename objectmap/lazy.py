"""Package namespaces that import their names on first use (PEP 562).

``objectmap --help`` imports every command's package to register its
subcommands; a package that imported its stages eagerly would load GTSAM,
SciPy and numba for a help text. A package instead declares which module
each public name lives in, and the name is imported when first asked for.
"""

from __future__ import annotations

import importlib
import sys
import types


class _LazyPackage(types.ModuleType):
    """A package whose public names win over its submodules of the same name.

    Importing ``objectmap.sim.simulate`` binds the module as the package's
    ``simulate``; the package's ``simulate`` is the function, as it was when
    the package imported it eagerly."""

    _lazy_names: frozenset[str] = frozenset()

    def __setattr__(self, name: str, value) -> None:
        if (name in self._lazy_names and isinstance(value, types.ModuleType)
                and value.__name__ == f"{self.__name__}.{name}"):
            return
        super().__setattr__(name, value)


def lazy_exports(package: str, names: dict[str, str]):
    """A module ``__getattr__`` for ``package`` serving ``names`` (public name -> module)."""
    module = sys.modules[package]
    module.__class__ = _LazyPackage
    module._lazy_names = frozenset(names)

    def __getattr__(name: str):
        source = names.get(name)
        if source is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(source), name)
        setattr(module, name, value)
        return value

    return __getattr__


def exports_of(module: str, *names: str) -> dict[str, str]:
    """``{name: module}`` for names that live in one module."""
    return {name: module for name in names}
