"""No-return sentinels and impossible ranges (objectmap/io/sentinel.py), on synthetic CARMEN logs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from objectmap.cli import main
from objectmap.io import open_log

SENTINEL = 32.767  # int16 max in mm


def _room_ranges(x: float, beams: int = 180) -> np.ndarray:
    """Ranges (cm, as SICK cm mode logs them) from (x, 0) in a 24 m × 16 m room, beams over 180°."""
    angles = np.linspace(-np.pi / 2, np.pi / 2, beams)
    dx, dy = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (12.0 - x) / dx, np.inf)
        ty = np.where(dy > 0, 8.0 / dy, np.where(dy < 0, -8.0 / dy, np.inf))
    return np.round(np.minimum(tx, ty), 2)


def _write_log(path: Path, *, sentinel: bool, scans: int = 30, far: float | None = None) -> Path:
    rng = np.random.default_rng(3)
    lines = []
    for i in range(scans):
        x = 0.05 * i
        r = _room_ranges(x)
        if sentinel:
            # a glass wall to the right and scattered dropouts: nothing came back
            r[20:45] = SENTINEL
            r[rng.choice(180, 15, replace=False)] = SENTINEL
        if far is not None and i == 5:
            r[90] = far
        nums = " ".join(f"{v:g}" for v in r)
        pose = f"{x:.6f} 0.000000 0.000000"
        stamp = 100.0 + 0.1 * i
        lines.append(f"FLASER 180 {nums} {pose} {pose} {stamp:.6f} host {stamp:.6f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_repeated_far_value_below_max_range_is_read_as_no_return(tmp_path):
    log = _write_log(tmp_path / "s.clf", sentinel=True)
    with open_log(log) as reader:
        scans = list(reader)
        quality = reader.quality
    assert quality["no_return_sentinels_m"] == [SENTINEL]
    assert len(scans) == 30
    for scan in scans:
        at = scan.ranges == SENTINEL
        assert at.sum() >= 25
        assert not (scan.valid & at).any() and scan.no_return[at].all()
        assert scan.valid.sum() >= 180 - 40 - 2  # the room's walls stay returns
    assert quality["sentinel_readings"] == sum(int((s.ranges == SENTINEL).sum()) for s in scans)

    with open_log(log, detect_sentinels=False) as reader:
        raw = list(reader)
    assert all((s.valid & (s.ranges == SENTINEL)).any() for s in raw)


def test_walls_are_not_sentinels(tmp_path):
    """A room logged in cm repeats a range exactly near each wall's normal: still no sentinel."""
    log = _write_log(tmp_path / "room.clf", sentinel=False)
    with open_log(log) as reader:
        scans = list(reader)
        assert reader.quality["no_return_sentinels_m"] == []
    assert scans[0].valid.sum() == 180


def test_info_and_run_json_report_the_sentinel(tmp_path, capsys):
    log = _write_log(tmp_path / "s.clf", sentinel=True)
    assert main(["info", str(log)]) == 0
    assert "no-return sentinels: 32.767 m" in capsys.readouterr().out
    out = tmp_path / "run"
    assert main(["run", str(log), "--out", str(out), "--quiet"]) == 0
    quality = json.loads((out / "run.json").read_text())["input_quality"]
    assert quality["no_return_sentinels_m"] == [SENTINEL] and quality["sentinel_readings"] > 0


def test_readings_beyond_the_physical_cap_are_no_returns_and_counted(tmp_path):
    log = _write_log(tmp_path / "far.clf", sentinel=False, far=900.0)
    with open_log(log, max_range=1000.0, physical_max_range=250.0) as reader:
        scans = list(reader)
        assert reader.quality["readings_beyond_physical_max"] == 1
    assert not scans[5].valid[90] and scans[5].no_return[90]
    assert scans[5].max_range == 250.0
    out = tmp_path / "run"
    assert main(["run", str(log), "--out", str(out), "--quiet", "--set", "sensor.max_range_m=1000"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["input_quality"]["readings_beyond_physical_max"] == 1
