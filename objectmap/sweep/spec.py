"""Sweep files: which configurations to run over which datasets.

A sweep file is YAML::

    base:                        # the configuration every run starts from
      config: ../default.yaml    # optional (default: the built-in defaults)
      overrides: [objects.enabled=false]
    datasets:
      - name: csail              # names a row of the table and a folder; [A-Za-z0-9_.-]
        log: $OBJECTMAP_DATA/carmen/mit-csail.clf   # the public datasets' folder (objectmap.datasets)
        relations: $OBJECTMAP_DATA/carmen/mit-csail.relations   # optional ground truth:
        # reference: traj.tum    #   a TUM trajectory (ATE, RPE over 1 m)
        # truth: sim-folder/     #   a simulator folder (objectmap.eval.all.evaluate_all)
        # bag_annotations: x.bag #   a bag with annotated people (CLEAR MOT)
        # format, scan_topic, odom_topic: as `objectmap run` takes them
      - name: intel
        log: $OBJECTMAP_DATA/carmen/intel-corrected.log.gz
        perturb_odometry: true   # corrected log: per seed, drifting odometry from its poses, which become the reference
        skip_bad_lines: true     # it has 4 scans stamped out of order
        overrides: [sensor.max_range_m=50]   # for this dataset only (applied before the grid's values)
      - name: hallway
        scenario: hallway        # a built-in scenario or a scenario file, simulated once per seed
        duration_s: 60           # optional: shorten the simulation
    grid:                        # cartesian product over dotted config keys
      objects.individuation.delta_I_m: [0.3, 0.5, 0.7]
    zip:                         # lists stepped through together (equal lengths)
      objects.tracking.delta_T_m: [0.5, 1.0]
      objects.tracking.delta_R_m: [0.005, 0.01]
    seeds: [0, 1]                # simulation / perturbation seeds
    metrics: ["slam.*", "tracking.mota"]   # names or glob patterns (default: all)

The configurations are the product of the grid's combinations and the zip's
rows (one configuration, the base, when there are neither). A dataset that is
*prepared* (a ``scenario``, or a log with ``perturb_odometry``) is run once
per seed; a plain log is run once whatever the seeds, because the pipeline is
deterministic and a seed would change nothing but the run id.

Everything is checked before a run starts, because a typo found after hours of
computing is hours lost: the sweep file's own keys, that every dataset file
exists, and every generated configuration, through
:func:`objectmap.config.load_config` with its overrides. Errors name the sweep
file and the key. A path may start with ``$OBJECTMAP_DATA``, the folder of the
public datasets (:mod:`objectmap.datasets`); other relative paths resolve
against the sweep file's folder. A missing file stops the sweep with every
missing file named (a dry run lists them and leaves their runs out).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from objectmap.config import (
    Config,
    ConfigError,
    ConfigLoader,
    _format_errors,
    load_config,
)
from objectmap.datasets import DATA_ENV, data_root, expand_data_path
from objectmap.errors import InputError
from objectmap.userfile import load_yaml_file

Scalar = bool | int | float | str | None


class SweepError(InputError):
    """A sweep file (or a sweep's output folder) that cannot be used."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BaseSpec(_Strict):
    config: str | None = Field(None, description="Config YAML; relative to the sweep file. None: the built-in defaults.")
    overrides: list[str] = Field(default_factory=list, description="section.key=value, as `objectmap run --set`.")


class DatasetSpec(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$", max_length=64)
    log: str | None = None
    format: Literal["carmen", "rosbag"] | None = None
    scan_topic: str | None = None
    odom_topic: str | None = None
    relations: str | None = None
    reference: str | None = None
    truth: str | None = None
    bag_annotations: str | None = None
    skip_bad_lines: bool = False
    perturb_odometry: bool = False
    scenario: str | None = None
    duration_s: float | None = Field(None, gt=0.0)
    overrides: list[str] = Field(default_factory=list, description="section.key=value for this dataset only (e.g. its sensor).")

    @model_validator(mode="after")
    def _one_source(self) -> DatasetSpec:
        if (self.log is None) == (self.scenario is None):
            raise ValueError("give exactly one of 'log' or 'scenario'")
        if self.scenario is not None:
            given = [k for k in _LOG_ONLY if getattr(self, k) not in (None, False)]
            if given:
                raise ValueError(f"{', '.join(given)}: only for a 'log' dataset (a scenario brings its own truth)")
        elif self.duration_s is not None:
            raise ValueError("duration_s: only for a 'scenario' dataset")
        if self.perturb_odometry and self.reference is not None:
            raise ValueError("perturb_odometry makes the log's own poses the reference; drop 'reference'")
        return self


_LOG_ONLY = (
    "format", "scan_topic", "odom_topic", "relations", "reference", "truth", "bag_annotations", "perturb_odometry", "skip_bad_lines",
)
_FILE_KEYS = ("log", "relations", "reference", "truth", "bag_annotations")


class SweepSpec(_Strict):
    base: BaseSpec = BaseSpec()
    datasets: list[DatasetSpec] = Field(min_length=1)
    grid: dict[str, list[Scalar]] = Field(default_factory=dict)
    zip: dict[str, list[Scalar]] = Field(default_factory=dict)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    metrics: list[str] = Field(default_factory=lambda: ["*"], min_length=1)


@dataclass(frozen=True)
class Dataset:
    """One dataset of a sweep, its paths absolute."""

    name: str
    index: int  # position in the sweep file: rows follow it
    log: Path | None = None
    format: str | None = None
    scan_topic: str | None = None
    odom_topic: str | None = None
    relations: Path | None = None
    reference: Path | None = None
    truth: Path | None = None
    bag_annotations: Path | None = None
    skip_bad_lines: bool = False
    perturb_odometry: bool = False
    scenario: str | None = None  # a built-in name, or an absolute path to a scenario file
    duration_s: float | None = None
    overrides: tuple[str, ...] = ()  # applied after the base's, before the grid's
    missing: tuple[str, ...] = ()  # files not found (only kept when missing files are allowed)

    @property
    def prepared(self) -> bool:
        """Whether the dataset is made per seed under DIR/datasets/ before runs use it."""
        return self.scenario is not None or self.perturb_odometry

    def reader_options(self) -> dict[str, str]:
        opts = {}
        if self.scan_topic:
            opts["scan_topic"] = self.scan_topic
        if self.odom_topic:
            opts["odom_topic"] = self.odom_topic
        return opts


@dataclass(frozen=True)
class Point:
    """One configuration of the sweep: the varied values and the validated config."""

    index: int
    values: tuple[tuple[str, Any], ...]  # (dotted key, value) in the sweep's parameter order
    overrides: tuple[str, ...]  # these values as load_config takes them (after the base's and the dataset's)


@dataclass(frozen=True)
class Sweep:
    path: Path
    base_config: Path | None
    base_overrides: tuple[str, ...]
    datasets: tuple[Dataset, ...]
    parameters: tuple[str, ...]  # varied keys: the grid's, then the zip's
    points: Points
    seeds: tuple[int, ...]
    metrics: tuple[str, ...]
    # validated configurations by their overrides: every one for a sweep of at most
    # MAX_CONFIGURATIONS, else the latest LATEST_CONFIGURATIONS (a million are
    # validated as they are used, and 10^4 held configurations are ~200 MB)
    configs: dict[tuple[str, ...], Config] = field(compare=False, repr=False, default_factory=dict)
    loader: ConfigLoader | None = field(compare=False, repr=False, default=None)  # the base file, read once

    @property
    def missing(self) -> tuple[str, ...]:
        return tuple(m for d in self.datasets for m in d.missing)

    def config(self, dataset: Dataset, point: Point) -> Config:
        """The effective configuration of ``point`` on ``dataset`` (base overrides, the dataset's, the point's)."""
        overrides = self.base_overrides + dataset.overrides + point.overrides
        cfg = self.configs.get(overrides)
        if cfg is None:
            shown = ", ".join(f"{k}={v!r}" for k, v in point.values) or "the base"
            where = f"configuration {point.index} ({shown})" + (
                f" on datasets[{dataset.index}] ({dataset.name})" if dataset.overrides else "")
            cfg = _config(self.path, where, self.base_config, list(overrides), self.loader)
            every = len(self.points) * max(1, len(self.datasets)) <= MAX_CONFIGURATIONS
            if len(self.configs) >= (MAX_CONFIGURATIONS if every else LATEST_CONFIGURATIONS):
                self.configs.pop(next(iter(self.configs)))
            self.configs[overrides] = cfg
        return cfg


@dataclass(frozen=True)
class Points(Sequence):
    """The sweep's configurations, made on demand from their index (grid
    combinations in ``itertools.product`` order, each with every zip row):
    a sweep of 10^6 configurations holds its value lists, not 10^6 points."""

    parameters: tuple[str, ...]
    grid: tuple[tuple[Any, ...], ...]  # the values of each grid key
    rows: tuple[tuple[Any, ...], ...]  # the zip's rows (one empty row without a zip)
    # each value's override_text, made once (YAML-dumping a value per point was slow)
    _texts: tuple[tuple[str, ...], ...] = field(init=False, repr=False, compare=False)
    _row_texts: tuple[tuple[str, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        keys = self.parameters[: len(self.grid)]
        object.__setattr__(self, "_texts", tuple(tuple(override_text(k, v) for v in options)
                                                 for k, options in zip(keys, self.grid)))
        zipped = self.parameters[len(self.grid):]
        object.__setattr__(self, "_row_texts", tuple(tuple(override_text(k, v) for k, v in zip(zipped, row))
                                                     for row in self.rows))

    def __len__(self) -> int:
        return math.prod(len(v) for v in self.grid) * len(self.rows)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"configuration {i} of {n}")
        combo, row = divmod(i, len(self.rows))
        picks = []
        for options in reversed(self.grid):  # the last key varies fastest
            combo, k = divmod(combo, len(options))
            picks.append(k)
        picks.reverse()
        values = tuple(options[k] for options, k in zip(self.grid, picks)) + self.rows[row]
        texts = tuple(t[k] for t, k in zip(self._texts, picks)) + self._row_texts[row]
        return Point(index=i, values=tuple(zip(self.parameters, values)), overrides=texts)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def override_text(key: str, value: Any) -> str:
    """``key=value`` that :func:`objectmap.config.load_config` reads back as
    exactly ``value`` (it parses values as YAML: ``1e-05`` would be a string
    there, ``1.0e-05`` is a float; a string ``"true"`` needs quotes)."""
    text = yaml.safe_dump(value, default_flow_style=True, allow_unicode=True)
    text = text.removesuffix("\n").removesuffix("\n...").strip()
    return f"{key}={text}"


def _read(path: Path) -> dict:
    data = load_yaml_file(path, SweepError, "sweep file")
    if not isinstance(data, dict):
        raise SweepError(f"{path}: expected a mapping with 'datasets' (and base, grid, zip, seeds, metrics), got {type(data).__name__}")
    return data


def _check_values(path: Path, spec: SweepSpec) -> None:
    for section in ("grid", "zip"):
        for key, values in getattr(spec, section).items():
            if not values:
                raise SweepError(f"{path}: {section}.{key}: an empty list of values")
            for i, v in enumerate(values):
                if isinstance(v, float) and not math.isfinite(v):
                    raise SweepError(f"{path}: {section}.{key}[{i}]: {v} is not a finite number")
    both = sorted(set(spec.grid) & set(spec.zip))
    if both:
        raise SweepError(f"{path}: {both[0]}: varied in both 'grid' and 'zip'; keep it in one")
    lengths = {k: len(v) for k, v in spec.zip.items()}
    if len(set(lengths.values())) > 1:
        shown = ", ".join(f"{k} has {n}" for k, n in lengths.items())
        raise SweepError(f"{path}: zip: the lists must have equal lengths ({shown})")
    names = [d.name for d in spec.datasets]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise SweepError(f"{path}: datasets[{i}].name: {name!r} is used twice")
    if len(set(spec.seeds)) != len(spec.seeds):
        raise SweepError(f"{path}: seeds: a seed is listed twice")


def _resolve(folder: Path, text: str) -> Path:
    p = Path(expand_data_path(text)[0]).expanduser()
    return (p if p.is_absolute() else folder / p).resolve()


def _missing_hint(values: list[str]) -> str:
    """Where the public datasets are looked for, when a missing file was under ``$OBJECTMAP_DATA``."""
    if not any(expand_data_path(v)[1] for v in values):
        return ""
    where = (f"${DATA_ENV} is {data_root()}" if os.environ.get(DATA_ENV)
             else f"${DATA_ENV} is not set, so they are looked for in {data_root()}")
    return (f"\n({where}: set it to the folder holding carmen/ and rosbag/; "
            "the README's 'Public datasets' says where to get each file)")


def _datasets(path: Path, spec: SweepSpec, allow_missing: bool) -> tuple[Dataset, ...]:
    folder = path.parent
    out = []
    all_missing: list[str] = []
    missing_values: list[str] = []
    for i, d in enumerate(spec.datasets):
        paths: dict[str, Path | None] = {}
        missing = []
        for key in _FILE_KEYS:
            value = getattr(d, key)
            paths[key] = None if value is None else _resolve(folder, value)
            if paths[key] is not None and not paths[key].exists():
                missing.append(f"{path}: datasets[{i}] ({d.name}).{key}: {paths[key]} does not exist")
                missing_values.append(value)
        scenario = d.scenario
        if scenario is not None and _looks_like_path(scenario):
            resolved = _resolve(folder, scenario)
            if not resolved.is_file():
                missing.append(f"{path}: datasets[{i}] ({d.name}).scenario: {resolved} does not exist")
                missing_values.append(scenario)
            scenario = str(resolved)
        all_missing.extend(missing)
        if scenario is not None and not missing:
            _check_scenario(path, i, d.name, scenario)
        out.append(
            Dataset(
                name=d.name,
                index=i,
                format=d.format,
                scan_topic=d.scan_topic,
                odom_topic=d.odom_topic,
                skip_bad_lines=d.skip_bad_lines,
                perturb_odometry=d.perturb_odometry,
                overrides=tuple(d.overrides),
                scenario=scenario,
                duration_s=d.duration_s,
                missing=tuple(missing),
                **paths,
            )
        )
    if all_missing and not allow_missing:
        raise SweepError("\n".join(all_missing) + _missing_hint(missing_values))
    return tuple(out)


def _check_scenario(path: Path, i: int, name: str, ref: str) -> None:
    """A built-in name must exist and a scenario file must be valid before
    anything is simulated."""
    from objectmap import sim

    where = f"{path}: datasets[{i}] ({name}).scenario"
    if not _looks_like_path(ref):
        builtins = sim.builtin_scenarios()
        if ref not in builtins:
            raise SweepError(f"{where}: {ref!r} is not a built-in scenario (built-in: {', '.join(builtins) or 'none'}); "
                             "a scenario file is given by its path (ending in .yaml)")
        return
    try:
        sim.load_scenario(ref)
    except InputError as exc:
        raise SweepError(f"{where}: {exc}") from None


def _looks_like_path(ref: str) -> bool:
    """Built-in scenarios are bare names (``hallway``); anything with a
    separator or a YAML suffix is a file."""
    return "/" in ref or "\\" in ref or ref.endswith((".yaml", ".yml"))


def _config(path: Path, where: str, base: Path | None, overrides: list[str],
            loader: ConfigLoader | None = None) -> Config:
    try:
        return loader(overrides) if loader is not None else load_config(base, overrides)
    except ConfigError as exc:
        raise SweepError(f"{path}: {where}: {exc}") from None


#: Configurations (grid combinations × zip rows) a sweep may have unless the caller allows more.
MAX_CONFIGURATIONS = 10_000
#: Validated configurations a larger sweep keeps (the plan meets each
#: configuration once per dataset, in order).
LATEST_CONFIGURATIONS = 256


def _points(path: Path, spec: SweepSpec, base: Path | None,
            max_configurations: int = MAX_CONFIGURATIONS) -> tuple[tuple[str, ...], Points]:
    # Counted before anything is expanded: 10 keys of 10 values are 10^10 configurations.
    count = math.prod(len(v) for v in spec.grid.values()) * (min(map(len, spec.zip.values())) if spec.zip else 1)
    if count > max_configurations:
        sizes = " × ".join(f"{k} ({len(v)})" for k, v in spec.grid.items()) or "the zip"
        raise SweepError(f"{path}: {sizes} make {count:,} configurations (× {len(spec.datasets)} datasets × "
                         f"{len(spec.seeds)} seeds), more than the limit of {max_configurations:,}; split the sweep, or "
                         "raise the limit with --max-configurations")
    base_overrides = list(spec.base.overrides)
    _config(path, "base", base, base_overrides)
    # Each value alone first: the error then names the one key and value at fault.
    for section in ("grid", "zip"):
        for key, values in getattr(spec, section).items():
            for i, v in enumerate(values):
                _config(path, f"{section}.{key}[{i}] = {v!r}", base, base_overrides + [override_text(key, v)])
    parameters = tuple(spec.grid) + tuple(spec.zip)
    rows = tuple(zip(*spec.zip.values())) if spec.zip else ((),)
    return parameters, Points(parameters, tuple(tuple(v) for v in spec.grid.values()), rows)


def _loader(path: Path, base: Path | None) -> ConfigLoader:
    try:
        return ConfigLoader(base)
    except ConfigError as exc:
        raise SweepError(f"{path}: base: {exc}") from None


def _check_configs(path: Path, spec: SweepSpec, base: Path | None, sweep: Sweep) -> None:
    """Each dataset's overrides, then (for a sweep of at most
    MAX_CONFIGURATIONS) every (dataset, configuration) through load_config, so
    a conflict is found before any run; a larger sweep's configurations are
    validated as the plan reaches them, each value alone having been checked."""
    for i, d in enumerate(spec.datasets):
        if d.overrides:
            _config(path, f"datasets[{i}] ({d.name}).overrides", base, list(spec.base.overrides) + list(d.overrides))
    if len(sweep.points) * max(1, len(sweep.datasets)) <= MAX_CONFIGURATIONS:
        for d in sweep.datasets:
            for p in sweep.points:
                sweep.config(d, p)


def load_sweep(path: str | Path, *, allow_missing: bool = False, max_configurations: int = MAX_CONFIGURATIONS) -> Sweep:
    """Read and check a sweep file; every configuration is validated.

    With ``allow_missing`` (a dry run) dataset files that do not exist are
    listed in :attr:`Sweep.missing` instead of being an error."""
    path = Path(path).expanduser().resolve()
    data = _read(path)
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise SweepError(_format_errors(str(path), exc)) from None
    _check_values(path, spec)
    base = None
    if spec.base.config is not None:
        base = _resolve(path.parent, spec.base.config)
        if not base.is_file():
            raise SweepError(f"{path}: base.config: {base} does not exist")
        if base.resolve() == path.resolve():
            raise SweepError(f"{path}: base.config: is this sweep file itself; expected a configuration file")
    parameters, points = _points(path, spec, base, max_configurations)
    sweep = Sweep(
        path=path,
        base_config=base,
        base_overrides=tuple(spec.base.overrides),
        datasets=_datasets(path, spec, allow_missing),
        parameters=parameters,
        points=points,
        seeds=tuple(spec.seeds),
        metrics=tuple(spec.metrics),
        loader=_loader(path, base),
    )
    _check_configs(path, spec, base, sweep)
    return sweep
