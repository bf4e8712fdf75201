"""The loaded configuration: the schema's sections, read from the file layout and checked across keys."""

from __future__ import annotations

import hashlib
import json
from typing import Any

import yaml
from pydantic import ValidationInfo, model_validator

from objectmap.config.checks import _conflicts, _memory_problem
from objectmap.config.layout import _pruned, _set_path, experimental_roots, from_layout
from objectmap.config.sections import EXPERIMENTAL, ConfigSchema


class Config(ConfigSchema):
    """The effective configuration a run uses: a file's layout merged into the sections, checked across keys."""

    @model_validator(mode="before")
    @classmethod
    def _from_file_layout(cls, data: Any, info: ValidationInfo) -> Any:
        """A file's ``experimental:`` section, merged into the sections its keys belong to."""
        migrate = bool((info.context or {}).get("migrate"))
        return from_layout(data, migrate) if isinstance(data, dict) else data

    @model_validator(mode="after")
    def _consistent(self) -> Config:
        """Settings that each validate but together would fail a stage at run time."""
        problems = _conflicts(self)
        if problems:
            raise ValueError("\n".join(problems))
        return self

    @model_validator(mode="after")
    def _fits_memory(self) -> Config:
        """Sizes derived from several keys, against ``limits.memory_budget_mb``."""
        problem = _memory_problem(self)
        if problem:
            raise ValueError(problem)
        return self

    def to_dict(self) -> dict[str, Any]:
        """The configuration in the file layout: the user's sections, then ``experimental``."""
        tree = self.model_dump(mode="json")
        moved: dict = {}
        for path in experimental_roots():
            *parents, leaf = path.split(".")
            node = tree
            for part in parents:
                node = node[part]
            _set_path(moved, path, node.pop(leaf))
        return {**_pruned(tree), EXPERIMENTAL: moved}

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, allow_unicode=True)

    def digest(self) -> str:
        """A stable hash of the effective configuration (independent of where a file writes a key)."""
        blob = json.dumps(self.model_dump(mode="json"), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]
