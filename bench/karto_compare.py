"""objectmap against Karto, whole processes on the same files (issue 27, "As light as Karto").

Karto is open_karto's Mapper with slam_karto's SPA solver, driven by the
``karto_carmen`` program that ``shared/tools/karto`` builds (its README says
how; nothing of it is part of objectmap). For every ``*-corrected.log.gz``
under ``--data`` the corrected poses are perturbed once into drifting
odometry (:func:`objectmap.eval.perturb_scans`, the corrected-logs bench's
``strong`` strength, one seed) and written as a FLASER log that both programs
read; ``mit-csail.clf`` is read as it is, with its own odometry, and scored
against its Kümmerle relations instead of an ATE. Each log is then run, one
process at a time, under ``/usr/bin/time -v``: Karto, objectmap with objects
off (the SLAM comparison) and objectmap with objects on (for its peak memory,
the issue's memory goal). CPU is user + sys seconds of the whole process.

    OBJECTMAP_DATA=~/objectmap_data python -m bench.karto_compare --json out/karto.json
    python -m bench.karto_compare --logs intel aces --objectmap-tree ../main
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import REPO, data_root, log, read_scans
from bench.corrected_logs import STRENGTHS
from objectmap.eval import absolute_trajectory_error, perturb_scans, read_relations, relation_errors
from objectmap.io.atomic import atomic_open, write_json
from objectmap.io.tum import read_tum

KARTO = Path("/tmp/karto/karto_carmen")
TIME = Path("/usr/bin/time")
STRENGTH = "strong"
MIT = "mit-csail.clf"
CORRECTED = "-corrected.log.gz"

_TIME_FIELDS = {
    "user_s": "User time (seconds)",
    "sys_s": "System time (seconds)",
    "max_rss_kb": "Maximum resident set size (kbytes)",
    "wall": "Elapsed (wall clock) time (h:mm:ss or m:ss)",
    "exit_status": "Exit status",
}
_KARTO_SUMMARY = re.compile(r"karto_carmen: scans (\d+) processed (\d+) loops_closed (\d+) mapper_s ([0-9.eE+-]+)")


def parse_time_v(text: str, source: str = "/usr/bin/time -v output") -> dict:
    """User, sys and CPU seconds, peak RSS (MiB), wall seconds and exit
    status from what GNU ``/usr/bin/time -v`` writes."""
    found: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.strip().rpartition(": ")
        for name, label in _TIME_FIELDS.items():
            if sep and key == label:
                found[name] = value.strip()
    missing = [label for name, label in _TIME_FIELDS.items() if name not in found]
    if missing:
        raise ValueError(f"{source}: no {', '.join(repr(m) for m in missing)} line (is it GNU time -v?)")
    try:
        user, system = float(found["user_s"]), float(found["sys_s"])
        rss_kb, status = int(found["max_rss_kb"]), int(found["exit_status"])
        wall = 0.0
        for part in found["wall"].split(":"):  # h:mm:ss or m:ss.ss
            wall = 60.0 * wall + float(part)
    except ValueError as e:
        raise ValueError(f"{source}: a field is not a number ({e})") from None
    return {"user_s": user, "sys_s": system, "cpu_s": user + system, "max_rss_mb": rss_kb / 1024.0,
            "wall_s": wall, "exit_status": status}


def parse_karto_summary(stdout: str, source: str = "karto_carmen stdout") -> dict:
    """The counts of karto_carmen's last summary line."""
    hits = _KARTO_SUMMARY.findall(stdout)
    if not hits:
        raise ValueError(f"{source}: no 'karto_carmen: scans N processed K loops_closed L mapper_s S' line")
    scans, processed, loops, mapper_s = hits[-1]
    return {"scans": int(scans), "processed": int(processed), "loops_closed": int(loops),
            "mapper_s": float(mapper_s)}


def flaser_line(ranges: np.ndarray, pose: np.ndarray, stamp: float) -> str:
    """One old-style FLASER line whose laser pose is its odometry (a zero
    mounting offset), the only kind karto_carmen reads. Poses keep every
    digit: objectmap's ATE on these logs moves by a tenth of a metre when
    the odometry is rounded to 1 µm, and the file should give what the
    corrected-logs bench gives from memory."""
    body = " ".join(f"{r:.4f}" for r in ranges.tolist())
    p = " ".join(repr(float(v)) for v in pose)
    return f"FLASER {len(ranges)} {body} {p} {p} {stamp!r} bench {stamp!r}"


def write_drifted(path: Path, scans, sensor_poses: np.ndarray) -> None:
    """The scans as a FLASER log whose odometry is the drifted *sensor* pose
    and whose mounting offset is zero: Karto has no offset of its own, so
    both programs then see the very same laser trajectory and readings."""
    max_range = scans[0].max_range
    if any(s.max_range != max_range for s in scans):
        raise ValueError(f"{path.name}: the scans state different maximum ranges; one FLASER log holds one")
    with atomic_open(path, "w") as fh:
        fh.write("# CARMEN Logfile: drifting odometry, written by bench.karto_compare\n")
        for name in ("offset", "side_offset", "angular_offset"):
            fh.write(f"PARAM robot_frontlaser_{name} 0 bench 0\n")
        fh.write(f"PARAM robot_front_laser_max {max_range:g} bench 0\n")
        for s, pose in zip(scans, sensor_poses):
            fh.write(flaser_line(s.ranges, pose, s.stamp) + "\n")


def check_geometry(original, written: Path) -> None:
    """The written log reads back as the same beams: FLASER states no
    angles, so both programs guess them from the beam count."""
    back, _ = read_scans(written, 1)
    a, b = original[0], back[0]
    if a.num_beams != b.num_beams or not np.allclose(a.angles, b.angles, atol=1e-5) or a.max_range != b.max_range:
        raise ValueError(f"{written}: its beams read back differently from the original's "
                         f"({a.num_beams} beams from {a.angles[0]:.6f} rad, max {a.max_range} m, against "
                         f"{b.num_beams} from {b.angles[0]:.6f} rad, max {b.max_range} m)")


def timed(cmd: list[str], stem: Path, *, cwd: Path | None = None, env: dict | None = None) -> dict:
    """``cmd`` under ``/usr/bin/time -v``; its console output goes beside
    ``stem``. Raises naming the command and the end of its stderr when it fails."""
    time_file = stem.with_suffix(".time.txt")
    out, err = stem.with_suffix(".stdout.txt"), stem.with_suffix(".stderr.txt")
    with open(out, "wb") as so, open(err, "wb") as se:
        status = subprocess.run([str(TIME), "-v", "-o", str(time_file), *cmd], cwd=cwd, env=env,
                                stdout=so, stderr=se, check=False).returncode
    if status != 0 or not time_file.is_file():
        tail = err.read_text(errors="replace")[-600:]
        raise RuntimeError(f"{' '.join(cmd[:4])} ... exited {status}: {tail}")
    usage = parse_time_v(time_file.read_text(), str(time_file))
    usage["stdout"] = out.read_text(errors="replace")
    return usage


def git_head(tree: Path) -> str:
    """Short HEAD of ``tree``, with ``+dirty`` when tracked files differ from it."""
    def git(*a: str) -> str:
        return subprocess.run(["git", "-C", str(tree), *a], capture_output=True, text=True, check=False).stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def run_objectmap(tree: Path, log_path: Path, out: Path, objects: bool) -> dict:
    """One ``objectmap run`` of ``tree``'s code: the usage and its trajectory."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "objectmap", "run", str(log_path), "--out", str(out), "--quiet",
           "--set", f"objects.enabled={'true' if objects else 'false'}"]
    usage = timed(cmd, out.parent / out.name, cwd=tree, env=env)
    usage["stamps"], usage["poses"] = read_tum(out / "trajectory.tum")
    return usage


def run_karto(binary: Path, log_path: Path, out_tum: Path, max_range: float) -> dict:
    usage = timed([str(binary), str(log_path), str(out_tum), "--max-range", f"{max_range:g}"],
                  out_tum.with_suffix(""))
    usage.update(parse_karto_summary(usage["stdout"], str(binary)))
    usage["stamps"], usage["poses"] = read_tum(out_tum)
    return usage


def accuracy(kind: str, reference, est_stamps: np.ndarray, est: np.ndarray, scans: int, who: str) -> float:
    """ATE RMSE (m) against the corrected poses, scans paired by order as
    the corrected-logs bench pairs them (some logs stamp every scan alike);
    for MIT CSAIL the mean translational relation error (m)."""
    if len(est) != scans:
        raise ValueError(f"{who}: {len(est)} poses for {scans} scans; both programs write one per scan")
    if kind == "relations":
        return relation_errors(reference, est_stamps, est).trans_mean_m
    order = np.arange(scans, dtype=np.float64)
    return absolute_trajectory_error(order, reference, order, est).rmse_m


def prepare(path: Path, tmp: Path, seed: int):
    """(log to run, metric kind, reference, scan count, odometry's own error, max range)."""
    scans, _ = read_scans(path)
    if path.name == MIT:
        rel_path = path.with_suffix(".relations")
        if not rel_path.is_file():
            raise FileNotFoundError(f"{rel_path}: the MIT CSAIL relations are needed to score it")
        rel = read_relations(rel_path)
        stamps = np.array([s.stamp for s in scans])
        odom = np.array([s.odometry.compose(s.sensor_offset).as_array() for s in scans])
        return path, "relations", rel, len(scans), relation_errors(rel, stamps, odom).trans_mean_m, scans[0].max_range
    drifted, truth, sensor = perturb_scans(scans, seed=seed, **STRENGTHS[STRENGTH])
    written = tmp / path.name.replace(CORRECTED, "-drifted.clf")
    write_drifted(written, drifted, sensor)
    check_geometry(scans, written)
    order = np.arange(len(scans), dtype=np.float64)
    odom_ate = absolute_trajectory_error(order, truth, order, sensor).rmse_m
    return written, "ate", truth, len(scans), odom_ate, scans[0].max_range


def measure(path: Path, tmp: Path, a: argparse.Namespace, karto: Path | None) -> dict:
    """One row: the three runs of one log, each its own process, one after another."""
    name = path.name.replace(CORRECTED, "").replace(".clf", "")
    run_log, kind, ref, n, odom_err, max_range = prepare(path, tmp, a.seed)
    row: dict = {"log": name, "scans": n, "metric": "ate_rmse_m" if kind == "ate" else "relation_trans_mean_m",
                 "odometry_error_m": odom_err, "max_range_m": max_range, "objectmap_commit": git_head(a.objectmap_tree)}
    if karto is not None:
        log(f"{name}: Karto")
        k = run_karto(karto, run_log, tmp / f"{name}-karto.tum", max_range)
        row["karto"] = {**_usage(k), "error_m": accuracy(kind, ref, k["stamps"], k["poses"], n, f"karto on {name}"),
                        **{f: k[f] for f in ("processed", "loops_closed", "mapper_s")}}
    for objects in (False, True):
        label = "objects_on" if objects else "objects_off"
        log(f"{name}: objectmap, {label.replace('_', ' ')}")
        o = run_objectmap(a.objectmap_tree, run_log, tmp / f"{name}-{label}", objects)
        row[f"objectmap_{label}"] = {**_usage(o), "error_m": accuracy(kind, ref, o["stamps"], o["poses"], n,
                                                                       f"objectmap ({label}) on {name}")}
    head = git_head(a.objectmap_tree)
    if head != row["objectmap_commit"]:
        row["objectmap_commit"] += f" -> {head}"  # the tree moved between this log's runs
    return row


def _usage(u: dict) -> dict:
    return {k: u[k] for k in ("cpu_s", "user_s", "sys_s", "wall_s", "max_rss_mb")}


def _f(v: float | None, digits: int) -> str:
    return "–" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def table(rows: list[dict]) -> str:
    """The comparison as Markdown: a row per log, then medians and the overall CPU ratio."""
    L = ["| log | scans | objectmap CPU (s) | Karto CPU (s) | ratio | objectmap peak MB, objects off / on | "
         "Karto MB | odometry error (m) | objectmap error (m) | Karto error (m) |",
         "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        off, on, k = r["objectmap_objects_off"], r["objectmap_objects_on"], r.get("karto")
        ratio = off["cpu_s"] / k["cpu_s"] if k and k["cpu_s"] > 0 else None
        mark = " (rel.)" if r["metric"] != "ate_rmse_m" else ""
        L.append(f"| {r['log']}{mark} | {r['scans']} | {_f(off['cpu_s'], 1)} | {_f(k and k['cpu_s'], 1)} | "
                 f"{_f(ratio, 1)}{'×' if ratio else ''} | {_f(off['max_rss_mb'], 0)} / {_f(on['max_rss_mb'], 0)} | "
                 f"{_f(k and k['max_rss_mb'], 0)} | {_f(r['odometry_error_m'], 3)} | {_f(off['error_m'], 3)} | "
                 f"{_f(k and k['error_m'], 3)} |")
    s = summary(rows)
    med = s["median"]
    L.append(f"| **median** | {_f(med['scans'], 0)} | {_f(med['objectmap_cpu_s'], 1)} | {_f(med['karto_cpu_s'], 1)} | "
             f"{_f(med['ratio'], 1)}× | {_f(med['objectmap_off_mb'], 0)} / {_f(med['objectmap_on_mb'], 0)} | "
             f"{_f(med['karto_mb'], 0)} | | {_f(med['objectmap_error_m'], 3)} | {_f(med['karto_error_m'], 3)} |")
    L += ["", f"Overall: objectmap {_f(s['objectmap_cpu_s'], 0)} CPU s, Karto {_f(s['karto_cpu_s'], 0)} "
          f"({_f(s['overall_ratio'], 2)}×); per log {_f(s['ratio_min'], 1)}–{_f(s['ratio_max'], 1)}×. "
          f"Lower error: objectmap on {s['objectmap_better']} of {s['compared']} logs.",
          "CPU: user + sys of the whole process (`/usr/bin/time -v`), objectmap with objects off. Error: ATE RMSE "
          "after SE(2) alignment against the corrected poses; (rel.) = mean translational Kümmerle relation error."]
    return "\n".join(L) + "\n"


def summary(rows: list[dict]) -> dict:
    """Medians over logs, totals, the overall CPU ratio (sum over sum) and the accuracy count."""
    both = [r for r in rows if r.get("karto")]
    off = [r["objectmap_objects_off"] for r in rows]
    ratios = [r["objectmap_objects_off"]["cpu_s"] / r["karto"]["cpu_s"] for r in both if r["karto"]["cpu_s"] > 0]

    def med(values) -> float | None:
        values = [v for v in values if v is not None and math.isfinite(v)]
        return float(np.median(values)) if values else None

    total_o = sum(r["objectmap_objects_off"]["cpu_s"] for r in both) if both else sum(o["cpu_s"] for o in off)
    total_k = sum(r["karto"]["cpu_s"] for r in both) if both else None
    return {
        "median": {"scans": med([r["scans"] for r in rows]), "objectmap_cpu_s": med([o["cpu_s"] for o in off]),
                   "karto_cpu_s": med([r["karto"]["cpu_s"] for r in both]), "ratio": med(ratios),
                   "objectmap_off_mb": med([o["max_rss_mb"] for o in off]),
                   "objectmap_on_mb": med([r["objectmap_objects_on"]["max_rss_mb"] for r in rows]),
                   "karto_mb": med([r["karto"]["max_rss_mb"] for r in both]),
                   "objectmap_error_m": med([o["error_m"] for o in off]),
                   "karto_error_m": med([r["karto"]["error_m"] for r in both])},
        "objectmap_cpu_s": total_o, "karto_cpu_s": total_k,
        "overall_ratio": total_o / total_k if total_k else None,
        "ratio_min": min(ratios) if ratios else None, "ratio_max": max(ratios) if ratios else None,
        "compared": len(both),
        "objectmap_better": sum(r["objectmap_objects_off"]["error_m"] < r["karto"]["error_m"] for r in both),
    }


def find_logs(data: Path, names: list[str] | None) -> list[Path]:
    logs = sorted(data.glob(f"*{CORRECTED}")) + ([data / MIT] if (data / MIT).is_file() else [])
    if not logs:
        raise FileNotFoundError(f"no *{CORRECTED} nor {MIT} under {data} (set $OBJECTMAP_DATA or --data)")
    if names:
        known = {p.name.replace(CORRECTED, "").replace(".clf", ""): p for p in logs}
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise SystemExit(f"--logs: no log named {', '.join(unknown)} under {data} (have: {', '.join(known)})")
        logs = [known[n] for n in names]
    return logs


def karto_binary(path: Path) -> Path | None:
    if os.access(path, os.X_OK):
        return path
    log(f"Karto is not built at {path}: measuring objectmap alone. Build it as shared/tools/karto/README.md "
        "says (build.sh ... /tmp/karto), or pass --karto PATH.")
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=data_root() / "carmen")
    ap.add_argument("--logs", nargs="+", metavar="NAME", help="e.g. intel mit-csail; default every log")
    ap.add_argument("--seed", type=int, default=1, help="seed of the drifting odometry (one per log)")
    ap.add_argument("--karto", type=Path, default=KARTO, help="the karto_carmen program")
    ap.add_argument("--objectmap-tree", type=Path, default=REPO, help="source tree whose objectmap is run")
    ap.add_argument("--json", type=Path, help="write the rows and the summary here")
    a = ap.parse_args(argv)
    if not os.access(TIME, os.X_OK):
        raise SystemExit(f"{TIME} is missing: install GNU time (apt-get install time)")
    a.objectmap_tree = a.objectmap_tree.resolve()
    logs, karto = find_logs(a.data, a.logs), karto_binary(a.karto)
    head = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "load_average_start": list(os.getloadavg()),
            "seed": a.seed, "strength": {STRENGTH: STRENGTHS[STRENGTH]}, "karto": str(karto) if karto else None,
            "objectmap_tree": str(a.objectmap_tree), "python": sys.executable}
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="objectmap-karto-") as tmp:
        for path in logs:
            rows.append(measure(path, Path(tmp), a, karto))
            r = rows[-1]
            log(f"{r['log']}: objectmap {r['objectmap_objects_off']['cpu_s']:.1f} CPU s, "
                f"Karto {r['karto']['cpu_s'] if r.get('karto') else float('nan'):.1f}")
            if a.json:  # after every log, so a long run cut short keeps what it measured
                a.json.parent.mkdir(parents=True, exist_ok=True)
                write_json(a.json, {**head, "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                                    "load_average_end": list(os.getloadavg()), "complete": len(rows) == len(logs),
                                    "rows": rows, "summary": summary(rows)})
    print(table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
