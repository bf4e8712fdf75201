"""A sweep's tables, plots and summary.

``DIR/results.csv`` and ``DIR/results.md`` hold one row per planned run — run
id, dataset, seed, the varied parameters, every collected metric, wall time,
status (``ok``, ``failed`` with its error, or ``pending``) — in the sweep
file's order (datasets, then configurations, then seeds), never in the order
runs happened to finish, so two executions of a sweep give the same table.
Both are rewritten atomically after every run.

``objectmap sweep report DIR`` adds ``DIR/plots/<parameter>.png`` (each
collected metric that varies at all against that parameter, one colour per
dataset: every run as a dot, the mean per value as a line) and ``DIR/summary.md`` (per dataset:
each metric's spread, and its mean per value of each parameter).
"""

from __future__ import annotations

import csv
import fnmatch
import io
import math
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from objectmap.io.atomic import atomic_open, write_text
from objectmap.sweep.metrics import TIMING_PREFIX
from objectmap.sweep.plan import (
    PLAN,
    PLAN_FORMAT,
    Plan,
    RunOutcome,
    outcome_from_disk,
)
from objectmap.sweep.spec import SweepError
from objectmap.userfile import load_json_file

CSV = "results.csv"
MARKDOWN = "results.md"
SUMMARY = "summary.md"
PLOTS = "plots"
FIXED_BEFORE = ("run_id", "dataset", "seed")
FIXED_AFTER = ("wall_s", "status", "error")


@dataclass(frozen=True)
class Row:
    run_id: str
    dataset: str
    seed: int | None
    params: tuple[tuple[str, Any], ...]
    status: str = "pending"
    metrics: dict = field(default_factory=dict)
    wall_s: float | None = None
    error: str | None = None
    metric_errors: dict = field(default_factory=dict)


def select_metrics(names: Iterable[str], patterns: Sequence[str]) -> list[str]:
    """Metric columns: for each pattern in the sweep's order, the names it
    matches (glob, case-sensitive), sorted; each name once."""
    names = sorted(set(names))
    out: list[str] = []
    for pattern in patterns:
        for name in names:
            if name not in out and fnmatch.fnmatchcase(name, pattern):
                out.append(name)
    return out


def format_value(v: Any) -> str:
    """A parameter value as the sweep file would spell it."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def _csv_number(v: Any) -> str:
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def _md_number(v: Any) -> str:
    """Four significant digits, in fixed point where that stays short (a
    count of 10931 readings reads better than 1.093e+04)."""
    if v is None:
        return ""
    if not isinstance(v, float):
        return str(v)
    if v == 0 or not math.isfinite(v):
        return f"{v:g}"
    magnitude = math.floor(math.log10(abs(v)))
    if -3 <= magnitude < 6:
        return f"{v:.{max(0, 3 - magnitude)}f}"
    return f"{v:.4g}"


def _md_cell(text: str, limit: int = 160) -> str:
    text = " ".join(str(text).split())
    if len(text) > limit:
        text = text[: limit - 1] + "…"
    return text.replace("|", "\\|")


def _one_line(text: str | None) -> str:
    return "" if text is None else " ".join(text.split())


class _PlanRows(Sequence):
    """A plan's rows made from its runs' indices, none held (pending rows carry nothing)."""

    def __init__(self, plan: Plan) -> None:
        self._runs = plan.runs

    def __len__(self) -> int:
        return len(self._runs)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        return Row(*self._runs.brief(i))


class Table:
    """The rows of a sweep, in plan order, updated as runs finish. Only the
    outcomes are held; the rows come from the plan as they are written."""

    #: With ``throttle``, the tables are rewritten only once this many times
    #: their last rewrite's duration has passed: a table of 10^6 rows is not
    #: rewritten after every run (each run's own folder has its outcome already).
    THROTTLE = 20.0

    def __init__(self, spec: str, parameters: Sequence[str], patterns: Sequence[str], rows: Sequence[Row]) -> None:
        self.spec = spec
        self.parameters = tuple(parameters)
        self.patterns = tuple(patterns)
        self._base = rows
        self._outcomes: dict[str, RunOutcome] = {}
        self._next_write = 0.0

    @classmethod
    def from_plan(cls, plan: Plan) -> Table:
        return cls(str(plan.sweep.path), plan.sweep.parameters, plan.sweep.metrics, _PlanRows(plan))

    @classmethod
    def from_folder(cls, out: str | Path) -> Table:
        """The table of a sweep folder as its runs left it (for the report)."""
        out = Path(out)
        if not (out / PLAN).is_file():
            raise SweepError(f"{out}: not a sweep folder ({PLAN} missing; run `objectmap sweep SPEC --out {out}` first)")
        plan = load_json_file(out / PLAN, SweepError, "sweep plan", max_bytes=256 << 20)
        if not isinstance(plan, dict) or plan.get("format") != PLAN_FORMAT:
            raise SweepError(f"{out / PLAN}: not a sweep plan (expected format {PLAN_FORMAT!r})")
        try:
            rows = [
                Row(r["run_id"], r["dataset"], r["seed"], tuple((k, v) for k, v in r["params"]))
                for r in plan["runs"]
            ]
            table = cls(plan["spec"], plan["parameters"], plan["metrics"], rows)
        except (KeyError, TypeError, ValueError) as exc:
            raise SweepError(f"{out / PLAN}: malformed sweep plan ({type(exc).__name__}: {exc})") from None
        for row in rows:
            outcome = outcome_from_disk(row.run_id, out / "runs" / row.run_id)
            if outcome is not None:
                table.set(row.run_id, outcome)
        return table

    def set(self, run_id: str, outcome: RunOutcome) -> None:
        self._outcomes[run_id] = outcome

    def status(self, run_id: str) -> str:
        outcome = self._outcomes.get(run_id)
        return "pending" if outcome is None else outcome.status

    def _row(self, base: Row) -> Row:
        o = self._outcomes.get(base.run_id)
        if o is None:
            return base
        return replace(base, status=o.status, metrics=dict(o.metrics), wall_s=o.wall_s, error=o.error,
                       metric_errors=dict(o.metric_errors))

    def iter_rows(self) -> Iterator[Row]:
        return (self._row(self._base[i]) for i in range(len(self._base)))

    def rows(self) -> list[Row]:
        return list(self.iter_rows())

    def metric_columns(self) -> list[str]:
        names = {k for o in self._outcomes.values() for k in o.metrics}
        return select_metrics(names, self.patterns)

    def counts(self) -> dict[str, int]:
        out = {"ok": 0, "failed": 0, "pending": 0}
        for o in self._outcomes.values():
            out[o.status] = out.get(o.status, 0) + 1
        out["pending"] = len(self._base) - sum(out.values())
        return out

    # ----------------------------------------------------------- writing
    def write_csv(self, fh: IO[str]) -> None:
        metrics = self.metric_columns()
        w = csv.writer(fh, lineterminator="\n")
        w.writerow([*FIXED_BEFORE, *self.parameters, *metrics, *FIXED_AFTER])
        for r in self.iter_rows():
            params = dict(r.params)
            w.writerow(
                [r.run_id, r.dataset, "" if r.seed is None else r.seed]
                + [format_value(params[p]) if p in params else "" for p in self.parameters]
                + [_csv_number(r.metrics.get(m)) for m in metrics]
                + [_csv_number(r.wall_s), r.status, _one_line(r.error)]
            )

    def write_markdown(self, fh: IO[str]) -> None:
        metrics = self.metric_columns()
        c = self.counts()
        head = [*FIXED_BEFORE, *self.parameters, *metrics, "wall_s", "status"]
        fh.write("\n".join([
            "# Sweep results",
            "",
            f"Sweep file `{self.spec}`: {len(self._base)} runs — {c['ok']} ok, {c['failed']} failed, {c['pending']} pending.",
            "",
            "| " + " | ".join(head) + " |",
            "| " + " | ".join("---" for _ in head) + " |",
        ]) + "\n")
        for r in self.iter_rows():
            params = dict(r.params)
            status = r.status if r.error is None else f"{r.status}: {r.error}"
            cells = (
                [r.run_id, r.dataset, "" if r.seed is None else str(r.seed)]
                + [format_value(params[p]) if p in params else "" for p in self.parameters]
                + [_md_number(r.metrics.get(m)) for m in metrics]
                + [_md_number(r.wall_s), status]
            )
            fh.write("| " + " | ".join(_md_cell(x) for x in cells) + " |\n")

    def to_csv(self) -> str:
        buf = io.StringIO()
        self.write_csv(buf)
        return buf.getvalue()

    def to_markdown(self) -> str:
        buf = io.StringIO()
        self.write_markdown(buf)
        return buf.getvalue()

    def write(self, out: str | Path, *, throttle: bool = False) -> None:
        """Rewrite ``results.csv`` and ``results.md``, a row at a time, atomically."""
        if throttle and time.monotonic() < self._next_write:
            return
        t0 = time.monotonic()
        out = Path(out)
        with atomic_open(out / CSV, "w") as fh:
            self.write_csv(fh)
        with atomic_open(out / MARKDOWN, "w") as fh:
            self.write_markdown(fh)
        self._next_write = time.monotonic() + self.THROTTLE * (time.monotonic() - t0)


# ------------------------------------------------------------------ report
def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return _is_number(v) and math.isfinite(v)


def _parameter_values(rows: Sequence[Row], parameter: str) -> list[Any]:
    """The parameter's values in first-appearance (spec) order."""
    seen: list[Any] = []
    for r in rows:
        v = dict(r.params).get(parameter)
        if not any(v == s and type(v) is type(s) for s in seen):
            seen.append(v)
    return seen


def _mean(values: Sequence[float]) -> float:
    return sum(values) / len(values)


def _std(values: Sequence[float]) -> float:
    m = _mean(values)
    return math.sqrt(sum((v - m) ** 2 for v in values) / len(values))


def _plot_parameter(table: Table, parameter: str, metrics: Sequence[str], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in table.rows() if r.status == "ok"]
    values = _parameter_values(table.rows(), parameter)
    numeric = all(_is_number(v) for v in values)
    datasets = list(dict.fromkeys(r.dataset for r in table.rows()))

    def x_of(v: Any) -> float:
        if numeric:
            return float(v)
        return float(next(i for i, s in enumerate(values) if s == v and type(s) is type(v)))

    cols = min(3, max(1, len(metrics)))
    nrows = math.ceil(len(metrics) / cols)
    width, height = 4.2 * cols, 3.2 * nrows + 0.5
    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    # Fixed margins in inches: a layout engine measures every tick label and
    # costs more than the drawing.
    fig.subplots_adjust(left=0.7 / width, right=1 - 0.2 / width, bottom=0.55 / height, top=1 - 0.75 / height,
                        wspace=0.35, hspace=0.75)
    for i, metric in enumerate(metrics):
        ax = fig.add_subplot(nrows, cols, i + 1)
        for k, name in enumerate(datasets):
            color = f"C{k % 10}"
            pts = [
                (x_of(dict(r.params)[parameter]), r.metrics[metric])
                for r in rows
                if r.dataset == name and parameter in dict(r.params) and _finite(r.metrics.get(metric))
            ]
            if not pts:
                continue
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=12, alpha=0.45, color=color)
            xs = sorted({p[0] for p in pts})
            ax.plot(xs, [_mean([y for x, y in pts if x == xv]) for xv in xs], "-o", ms=3, color=color, label=name)
        ax.set_title(metric, fontsize=9)
        ax.set_xlabel(parameter, fontsize=8)
        ax.tick_params(labelsize=7)
        if not numeric:
            ax.set_xticks(range(len(values)), [format_value(v) for v in values])
        if i == 0 and datasets:
            ax.legend(fontsize=7)
    fig.suptitle(f"metrics against {parameter} (dots: runs; line: mean per value)", fontsize=10)
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, format="png", dpi=100)


def _summary(table: Table, metrics: Sequence[str]) -> str:
    c = table.counts()
    lines = [
        "# Sweep summary",
        "",
        f"Sweep file `{table.spec}`: {sum(c.values())} runs — {c['ok']} ok, {c['failed']} failed, {c['pending']} pending.",
        f"Varied: {', '.join(f'`{p}`' for p in table.parameters) or 'nothing (the base configuration only)'}.",
    ]
    for name in dict.fromkeys(r.dataset for r in table.rows()):
        rows = [r for r in table.rows() if r.dataset == name]
        ok = [r for r in rows if r.status == "ok"]
        failed = [r for r in rows if r.status == "failed"]
        lines += ["", f"## {name}", "", f"{len(rows)} runs: {len(ok)} ok, {len(failed)} failed, {len(rows) - len(ok) - len(failed)} pending."]
        for r in failed:
            lines.append(f"- run `{r.run_id}` failed: {_md_cell(r.error or '', 300)}")
        undefined: dict[str, list[str]] = {}
        for r in ok:
            for metric, why in r.metric_errors.items():
                undefined.setdefault(metric, []).append(why)
        for metric, whys in undefined.items():
            lines.append(f"- `{metric}` undefined in {len(whys)} of {len(ok)} ok runs, e.g.: {_md_cell(whys[0], 300)}")
        present = [m for m in metrics if any(_finite(r.metrics.get(m)) for r in ok)]
        if not present:
            continue

        def where(r: Row) -> str:
            shown = ", ".join(f"{k}={format_value(v)}" for k, v in r.params)
            seed = "" if r.seed is None else f" seed {r.seed}"
            return f"`{r.run_id}` {shown}{seed}".strip()

        lines += ["", "| metric | runs | mean | std | min | at | max | at |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for m in present:
            have = [r for r in ok if _finite(r.metrics.get(m))]
            vals = [r.metrics[m] for r in have]
            lo = min(have, key=lambda r: r.metrics[m])
            hi = max(have, key=lambda r: r.metrics[m])
            lines.append(
                f"| {m} | {len(vals)} | {_md_number(_mean(vals))} | {_md_number(_std(vals))} | "
                f"{_md_number(lo.metrics[m])} | {_md_cell(where(lo), 80)} | {_md_number(hi.metrics[m])} | {_md_cell(where(hi), 80)} |"
            )
        for p in table.parameters:
            values = _parameter_values(rows, p)
            lines += [
                "",
                f"Mean per value of `{p}`:",
                "",
                "| metric | " + " | ".join(format_value(v) for v in values) + " |",
                "| --- | " + " | ".join("---" for _ in values) + " |",
            ]
            for m in present:
                cells = []
                for v in values:
                    got = [
                        r.metrics[m]
                        for r in ok
                        if _finite(r.metrics.get(m)) and p in dict(r.params)
                        and dict(r.params)[p] == v and type(dict(r.params)[p]) is type(v)
                    ]
                    cells.append(_md_number(_mean(got)) if got else "")
                lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _distinct(table: Table, metric: str) -> set:
    return {r.metrics[metric] for r in table.rows() if r.status == "ok" and _finite(r.metrics.get(metric))}


@dataclass(frozen=True)
class Report:
    summary: Path
    plots: tuple[Path, ...]
    tables: tuple[Path, ...]


def report(out: str | Path) -> Report:
    """Plots and the per-dataset summary of a sweep folder (complete or not);
    the tables are rewritten from the run folders too."""
    out = Path(out)
    table = Table.from_folder(out)
    table.write(out)
    metrics = table.metric_columns()
    plots = []
    varying = [m for m in metrics if len(_distinct(table, m)) > 1]  # a flat line says nothing the summary does not
    if varying:
        (out / PLOTS).mkdir(exist_ok=True)
        for p in table.parameters:
            path = out / PLOTS / f"{p}.png"
            _plot_parameter(table, p, varying, path)
            plots.append(path)
    write_text(out / SUMMARY, _summary(table, metrics))
    return Report(out / SUMMARY, tuple(plots), (out / CSV, out / MARKDOWN))


def comparable(csv_text: str) -> list[dict[str, str]]:
    """A results table without what differs between two executions of the
    same runs (wall time and ``time.*`` costs): to compare executors."""
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    return [{k: v for k, v in r.items() if k != "wall_s" and not k.startswith(TIMING_PREFIX)} for r in rows]
