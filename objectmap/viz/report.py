"""``objectmap report RUN_DIR``: one self-contained HTML page about a run.

``report.html`` holds everything inline — the figures as base64 PNG data
URIs, the style sheet, a few lines of script — so it can be mailed, attached
to a CI run or opened from a USB stick, with no folder of images to keep
next to it and nothing fetched from the network. Sections: figures (see
:mod:`objectmap.viz.figures`), configuration (``config.yaml`` verbatim),
counts, metrics (``eval.json`` / ``eval.md`` from ``objectmap eval all`` when
present) and timings (``run.json`` ``stage_seconds``).

After the page has loaded, its script writes ``data-loaded="N/M"`` on
``<body>`` (N of the M images decoded), which a headless browser's
``--dump-dom`` can read back: the test of the report uses it.
"""

from __future__ import annotations

import base64
import html
import json
import tempfile
from pathlib import Path

from objectmap.errors import displayable
from objectmap.io.atomic import write_text
from objectmap.viz.run_folder import RunFolder, RunFolderError

SECTIONS = ("figures", "configuration", "counts", "metrics", "timings")

_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0 auto; max-width: 1500px;
       padding: 0 1.5em 3em; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: 0.2em; margin-top: 2em; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { color: #444; margin-top: 0.4em; max-width: 70em; }
table { border-collapse: collapse; margin: 0.5em 0; } td, th { border: 1px solid #ccc; padding: 0.25em 0.7em; }
th { background: #f3f3f3; text-align: left; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
pre { background: #f7f7f7; border: 1px solid #ddd; padding: 0.8em; overflow-x: auto; font-size: 0.9em; }
.missing { color: #a33; } .meta { color: #555; }
"""

# Counts images that decoded, for headless checks (see module doc).
_SCRIPT = """
window.addEventListener("load", function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; } }
  document.body.setAttribute("data-loaded", ok + "/" + imgs.length);
});
"""


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _table(rows: list[tuple], header: tuple[str, ...]) -> str:
    def cell(v) -> str:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return f"<td>{_e(v)}</td>"
        return f'<td class="num">{v:.6g}</td>' if isinstance(v, float) else f'<td class="num">{v}</td>'

    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(cell(v) for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _figures(run: RunFolder, folder: Path) -> str:
    """Every figure as an inline PNG, or a line saying why it could not be drawn."""
    from objectmap.viz.figures import FIGURES

    parts = []
    for spec in FIGURES:
        try:
            png = spec.draw(run, folder / spec.filename)
        except RunFolderError as exc:
            # A run made with an output turned off (say, output.graph) lacks a file.
            parts.append(f'<figure id="fig-{spec.name}"><p class="missing">{_e(spec.title)} not drawn: {_e(exc)}</p>'
                         "</figure>")
            continue
        raw = png.read_bytes()
        data = base64.b64encode(raw).decode("ascii")
        # The PNG's own size (IHDR): a grid of panels is as tall as its panels need.
        w, h = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
        parts.append(
            f'<figure id="fig-{spec.name}"><img src="data:image/png;base64,{data}" width="{w}" height="{h}" '
            f'alt="{_e(spec.title)}"><figcaption><b>{_e(spec.title)}.</b> {_e(spec.caption)}</figcaption></figure>'
        )
    return "\n".join(parts)


def counts_section(run: RunFolder) -> str:
    """The run's counts (run.json), with the dynamic fraction of readings worked out."""
    counts = run.counts
    if not counts:
        return '<p class="missing">run.json records no counts.</p>'
    rows: list[tuple] = [(k, v) for k, v in counts.items()]
    readings = sum(int(counts.get(f"readings_{k}", 0)) for k in ("static", "dynamic", "unlabelled"))
    if readings:
        rows.append(("dynamic fraction of readings", counts.get("readings_dynamic", 0) / readings))
    return _table(rows, ("count", "value"))


def metrics_section(run: RunFolder) -> str:
    """``eval.json``'s flat metrics as a table and ``eval.md`` verbatim, or how to get them."""
    parts = []
    doc = run.eval_metrics
    if doc is not None:
        metrics = doc.get("metrics")
        if isinstance(metrics, dict) and all(not isinstance(v, (dict, list)) for v in metrics.values()):
            rows = [(k, "–" if v is None else v) for k, v in metrics.items()]  # None: undefined (NaN)
            parts.append(_table(rows, ("metric", "value")))
        else:  # not the flat form `objectmap eval all` writes: show it as it is
            parts.append(f"<pre>{_e(json.dumps(doc, indent=1))}</pre>")
    md = run.eval_markdown
    if md is not None:
        parts.append(f"<details{'' if parts else ' open'}><summary>eval.md (every stage's details)</summary>"
                     f"<pre>{_e(md)}</pre></details>")
    if not parts:
        return ("<p>No evaluation in this run folder (run <code>objectmap eval all</code> to add eval.json "
                "and eval.md).</p>")
    return "\n".join(parts)


def timings_section(run: RunFolder) -> str:
    """Seconds and milliseconds per scan of each stage (run.json ``stage_seconds``)."""
    stages = run.stage_seconds
    scans = max(1, int(run.counts.get("scans", 0) or 0))
    if not stages:
        return '<p class="missing">run.json records no stage timings.</p>'
    rows = [(k, v, 1000.0 * v / scans) for k, v in stages.items()]
    out = _table(rows, ("stage", "seconds", "ms per scan"))
    secs = run.info.get("seconds") or {}
    if secs:
        out += (f"<p>{_e(secs.get('wall'))} s wall for {_e(secs.get('data'))} s of data "
                f"({_e(run.info.get('realtime_factor'))}× real time).</p>")
    return out


def changes_section(run: RunFolder) -> str | None:
    """What became of the earlier session's objects (``changes.json``), or None for a run not ``--from`` one."""
    doc = run.changes
    if doc is None:
        return None
    if not doc["known"] and not doc["added"]:
        return "<p>The earlier session knew no object, and this one classified none.</p>"

    def where(o) -> str:
        try:
            return ", ".join(f"{float(v):.2f}" for v in o["position"])
        except (TypeError, KeyError, ValueError):  # shown as it is, not refused: the rest of the page stands
            return "?"

    rows: list[tuple] = []
    for e in doc["known"]:
        if not isinstance(e, dict):
            continue
        k, now = e.get("known") or {}, e.get("now") or {}
        rows.append((k.get("id"), k.get("category"), where(k), e.get("status"), e.get("scans_empty"),
                     e.get("scans_occupied"), "–" if not now else f"{now.get('id')} ({now.get('category')}) at {where(now)}"))
    for o in (o for o in doc["added"] if isinstance(o, dict)):
        rows.append(("–", "–", "–", "added", "–", "–", f"{o.get('id')} ({o.get('category')}) at {where(o)}"))
    counts = ", ".join(f"{v} {k}" for k, v in doc["counts"].items()) if isinstance(doc["counts"], dict) else ""
    return (_table(rows, ("known object", "category", "stood at (m)", "now", "scans empty", "scans occupied",
                          "this session's object (category)")) + f"<p>{_e(counts)}.</p>")


def render_report(run: RunFolder, figure_folder: Path) -> str:
    """The page as a string; figures are drawn into ``figure_folder``."""
    info = run.info
    source = (info.get("input") or {}).get("path", "unknown input")
    title = f"objectmap run: {Path(str(source)).name}"
    versions = info.get("versions") or {}
    meta = (f"input <code>{_e(source)}</code> · status <b>{_e(info.get('status'))}</b> · started "
            f"{_e(info.get('started', '?'))} · objectmap {_e(versions.get('objectmap', '?'))} · config "
            f"{_e(info.get('config_hash', '?'))}")
    if run.log_problem is not None:
        meta += f'<br><span class="missing">Input log not re-read: {_e(run.log_problem)}.</span>'
    if info.get("status") != "ok":
        meta += f'<br><span class="missing">The run did not finish: {_e(info.get("error", ""))}</span>'
    sections = {
        "figures": ("Figures", _figures(run, figure_folder)),
        "configuration": ("Configuration", f"<pre>{_e(run.config_text)}</pre>"),
        "counts": ("Counts", counts_section(run)),
        **({} if (changes := changes_section(run)) is None else {"changes": ("What changed", changes)}),
        "metrics": ("Metrics", metrics_section(run)),
        "timings": ("Timings", timings_section(run)),
    }
    nav = " · ".join(f'<a href="#{k}">{_e(t)}</a>' for k, (t, _) in sections.items())
    body = "\n".join(f'<section id="{k}"><h2>{_e(t)}</h2>\n{content}\n</section>' for k, (t, content) in sections.items())
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{_e(title)}</title>"
        f"<style>{_STYLE}</style></head>\n<body>\n<h1>{_e(title)}</h1>\n<p class=\"meta\">{meta}</p>\n"
        f"<p>{nav}</p>\n{body}\n<script>{_SCRIPT}</script>\n</body></html>\n"
    )


def write_report(run_dir: str | Path, *, truth: str | Path | None = None, out: str | Path | None = None,
                 keep_figures: str | Path | None = None) -> Path:
    """Write ``run_dir/report.html`` (or ``out``) atomically and return its path.

    ``truth`` is a TUM file of true sensor poses for the SLAM error panel
    (default: ``truth.tum`` in the run folder or next to the log);
    ``keep_figures`` a folder to keep the PNGs in as well."""
    run = RunFolder(Path(run_dir), truth=None if truth is None else Path(truth))
    _ = run.info  # a folder without a readable run.json is not a run: fail before drawing anything
    target = Path(out) if out is not None else run.path / "report.html"
    if keep_figures is not None:
        folder = Path(keep_figures)
        folder.mkdir(parents=True, exist_ok=True)
        page = render_report(run, folder)
    else:
        with tempfile.TemporaryDirectory(prefix="objectmap-report-") as tmp:
            page = render_report(run, Path(tmp))
    write_text(target, displayable(page))
    return target
