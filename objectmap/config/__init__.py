"""Typed configuration.

Every parameter of the method is named exactly once, here, with its unit and
a pointer to the section of Modayil & Kuipers, *Towards Bootstrap Learning for
Object Discovery* that defines it; docs/parameters.md says why each default is
what it is. ``configs/default.yaml`` is generated from this schema
(``python -m objectmap.config --write-default``).

A user's file holds the paper's symbols, the sensor and a few budgets. The
rest (tuning of the SLAM front and back end, the ablation switches that
reproduce the paper's plain reading, the live driver's timings) is marked
:func:`experimental`: a file writes it under ``experimental:`` at the same
path (``experimental.grid.neighbour_rule``), while the loaded :class:`Config`
keeps it in its own section (``cfg.grid.neighbour_rule``), so a stage reads one
section. Unknown keys (with the closest valid ones), wrong types, out-of-range
values and settings that conflict are rejected with a :class:`ConfigError`
that names the file and the dotted keys.

The package: :mod:`~objectmap.config.sections` (the schema, every key's unit,
range and description), :mod:`~objectmap.config.layout` (where a file writes a
key), :mod:`~objectmap.config.checks` (settings that conflict across keys),
:mod:`~objectmap.config.model` (:class:`Config`),
:mod:`~objectmap.config.loading` (files, ``--set`` overrides, errors) and
:mod:`~objectmap.config.generate` (the generated files).
"""

from __future__ import annotations

from objectmap.config.generate import default_yaml, main, parameters_table
from objectmap.config.layout import closest_keys, user_keys
from objectmap.config.loading import ConfigError, ConfigLoader, _format_errors, load_config, validate
from objectmap.config.model import Config
from objectmap.config.sections import (
    REFERENCE_MAX_CELLS,
    RIM_MAX_CELLS,
    CategorizationConfig,
    ChangesConfig,
    GraphConfig,
    GridConfig,
    IndividuationConfig,
    LiveConfig,
    LocalGridConfig,
    LoopClosureConfig,
    MatcherConfig,
    ObjectsConfig,
    SensorConfig,
    ShapeConfig,
    SlamConfig,
    SmoothingConfig,
    TrackingConfig,
)

__all__ = [
    "REFERENCE_MAX_CELLS",
    "RIM_MAX_CELLS",
    "CategorizationConfig",
    "ChangesConfig",
    "Config",
    "ConfigError",
    "ConfigLoader",
    "GraphConfig",
    "GridConfig",
    "IndividuationConfig",
    "LiveConfig",
    "LocalGridConfig",
    "LoopClosureConfig",
    "MatcherConfig",
    "ObjectsConfig",
    "SensorConfig",
    "ShapeConfig",
    "SlamConfig",
    "SmoothingConfig",
    "TrackingConfig",
    "closest_keys",
    "default_yaml",
    "load_config",
    "main",
    "parameters_table",
    "user_keys",
    "validate",
]
