"""``objectmap live``: the reader thread, the recording, the pipeline, the
outputs — in-process through the emulators, and as a subprocess stopped by
SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from objectmap.cli import main
from objectmap.config import load_config
from objectmap.io import open_log
from objectmap.io.carmen import write_carmen
from objectmap.io.mapfile import read_pgm
from objectmap.io.sensors import make_driver
from objectmap.io.sensors.emulate import (
    FaultPlan,
    HokuyoEmulator,
    SickEmulator,
    load_scans,
)
from objectmap.io.tum import read_tum
from objectmap.live import LiveSession
from objectmap.pipeline import Pipeline
from objectmap.run import read_labels
from objectmap.types import Pose

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]
N = 30


@pytest.fixture(scope="module")
def scans():
    return load_scans(DATA / "mit-csail-head.clf.gz")[:N]


# The emulators compress the log's timing (speed 0, or a fixed --hz), so host
# receive stamps no longer match the motion recorded; the constant-velocity
# prior would then predict jumps the matcher cannot recover from. The
# stationary prior leaves registration to the matcher alone, which the MIT
# CSAIL head's motion per scan allows.
STEADY = ["slam.motion.model=stationary"]


def config(*overrides):
    # Processing every scan makes the outcome independent of the machine's speed.
    return load_config(overrides=["experimental.live.skip_stale=false", "live.snapshot_period_s=0.3", *STEADY, *overrides])


def run_session(emu, sensor, out, cfg, **kwargs):
    driver = make_driver(sensor, emu.path, min_range=cfg.sensor.min_range_m, stall_s=0.3, reconnect_max_s=0.2)
    session = LiveSession(driver, Pipeline(cfg), out, config=cfg.live, **kwargs)
    return session, session.run()


def check_outputs(out: Path, processed: int, recorded: int) -> dict:
    """Every output of a run folder is there and loads."""
    run = json.loads((out / "run.json").read_text())
    stamps, poses = read_tum(out / "trajectory.tum")
    assert len(stamps) == processed and poses.shape == (processed, 3)
    assert len((out / "tracks.jsonl").read_text().splitlines()) == processed
    label_stamps, _ = read_labels(out / "labels.npz")
    assert len(label_stamps) == processed
    meta = yaml.safe_load((out / "map.yaml").read_text())
    assert read_pgm(out / meta["image"]).size > 0
    for name in ("scene.json", "objects.json", "categories.json"):
        json.loads((out / name).read_text())
    assert (out / "graph.g2o").read_text().startswith("VERTEX_SE2")
    with open_log(out / "recording.clf") as log:
        assert sum(1 for _ in log) == recorded
    return run


@pytest.mark.parametrize("emulator_cls, sensor", [(SickEmulator, "sick"), (HokuyoEmulator, "hokuyo")])
def test_every_scan_sent_is_recorded_and_processed(tmp_path, scans, emulator_cls, sensor):
    with emulator_cls(scans, speed=0) as emu:
        _, summary = run_session(emu, sensor, tmp_path, config(), max_scans=N)
    s = summary.stats
    assert summary.status == "ok"
    assert emu.counts.scans_sent == s.received == s.recorded == s.processed == N
    run = check_outputs(tmp_path, N, N)
    assert run["status"] == "ok" and run["counts"]["scans"] == N and run["live"]["processed"] == N
    assert run["sensor"]["telegrams_ok"] == N and run["live"]["latency_ms"]["p50"] > 0
    assert s.fsyncs >= 1


def test_faults_and_a_port_drop_lose_no_good_scan(tmp_path, scans, slow_open_flush):
    faults = FaultPlan(garbage=0.2, corrupt=0.1, drop=0.1, reopens=((15, 0.5),), seed=5)
    with HokuyoEmulator(scans, speed=0, faults=faults, link=tmp_path / "laser") as emu:
        def stop_when_all_good_scans_arrived(reading, result):
            if emu.finished.is_set() and session.stats.recorded == emu.counts.scans_clean:
                session.request_stop("all sent")

        driver = make_driver("hokuyo", emu.path, min_range=0.05, reconnect_max_s=0.2)
        session = LiveSession(driver, Pipeline(config()), tmp_path / "out", on_result=stop_when_all_good_scans_arrived,
                              duration_s=30)
        summary = session.run()
        clean = emu.counts.scans_clean
    link = json.loads((tmp_path / "out" / "run.json").read_text())["sensor"]
    assert emu.counts.reopens == 1 and link["disconnects"] == 1 and link["reconnects"] == 1
    assert link["telegrams_bad"] == emu.counts.corrupted + emu.counts.dropped > 0
    assert summary.stats.recorded == summary.stats.processed == clean
    # recording resumed after the drop: scans recorded after the reconnect are in the log
    with open_log(tmp_path / "out" / "recording.clf") as log:
        assert sum(1 for _ in log) == clean
    assert clean > 15


@pytest.mark.parametrize("in_child", [True, False], ids=["forked", "inline"])
def test_snapshots_mid_session_are_whole_and_never_outlive_the_final_outputs(tmp_path, scans, in_child):
    seen = []
    run = tmp_path / "run.json"

    def running():
        return run.exists() and json.loads(run.read_text())["status"] == "running"

    def look(reading, result):
        if session.stats.processed == N // 2:  # half-way, wait for a snapshot however loaded the machine is
            _wait_for(running, 30, "a snapshot mid-session")
        if running():
            # Between scans: whatever a snapshot has put in place so far is whole.
            lines = (tmp_path / "tracks.jsonl").read_text().splitlines()
            seen.append(len(lines))
            assert all(json.loads(line)["stamp"] is not None for line in lines)
            json.loads((tmp_path / "scene.json").read_text())

    cfg = config(f"experimental.live.snapshot_in_child={str(in_child).lower()}", "live.snapshot_period_s=0.05")
    with SickEmulator(scans, speed=0) as emu:
        driver = make_driver("sick", emu.path, min_range=cfg.sensor.min_range_m, stall_s=0.3, reconnect_max_s=0.2)
        session = LiveSession(driver, Pipeline(cfg), tmp_path, config=cfg.live, max_scans=N, on_result=look)
        summary = session.run()
    s = summary.stats
    assert s.snapshots >= 1 and s.snapshots_failed == 0 and seen and max(seen) <= N
    run = check_outputs(tmp_path, N, N)  # the final outputs, all N scans: no late snapshot overwrote them
    assert run["status"] == "ok" and run["live"]["snapshots"] == s.snapshots
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_a_failed_fork_writes_snapshots_inline(tmp_path, scans, monkeypatch):
    import objectmap.live.session as live_session

    def no_fork():
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(live_session.os, "fork", no_fork)
    messages = []
    cfg = config("experimental.live.snapshot_in_child=true", "live.snapshot_period_s=0.05")
    with SickEmulator(scans, speed=0) as emu:
        _, summary = run_session(emu, "sick", tmp_path, cfg, max_scans=N, log=messages.append,
                                 on_result=lambda reading, result: time.sleep(0.01))
    assert summary.status == "ok" and summary.stats.snapshots >= 1
    assert sum("cannot fork a snapshot writer" in m for m in messages) == (1 if live_session._FORK_SAFE else 0)
    check_outputs(tmp_path, N, N)


def test_stale_scans_are_skipped_but_recorded(tmp_path, scans):
    class Slow(Pipeline):
        def step(self, scan):
            time.sleep(0.05)  # 20 scans/s at best, the sensor sends 60
            return super().step(scan)

    cfg = load_config(overrides=["live.max_lag_s=0.2", "live.snapshot_period_s=10", *STEADY])
    with SickEmulator(scans, hz=60) as emu:
        driver = make_driver("sick", emu.path, min_range=0.05)
        messages = []
        session = LiveSession(driver, Slow(cfg), tmp_path, max_scans=N, log=messages.append)
        summary = session.run()
    s = summary.stats
    assert s.recorded == N and s.skipped_stale > 0 and s.lag_episodes >= 1
    assert s.processed + s.skipped_stale + s.skipped_overflow == N
    assert any("behind" in m and "skipping stale scans" in m for m in messages)
    check_outputs(tmp_path, s.processed, N)


def test_wheel_odometry_from_the_hook_is_recorded_and_replayed(tmp_path, scans):
    t0 = time.time()

    def odometry(stamp):
        return Pose(0.1 * (stamp - t0), 0.0, 0.01 * (stamp - t0))

    with HokuyoEmulator(scans[:10], speed=0) as emu:
        _, summary = run_session(emu, "hokuyo", tmp_path, config(), max_scans=10, odometry=odometry)
    assert summary.stats.recorded == 10 and summary.stats.odometry_missing == 0
    with open_log(tmp_path / "recording.clf") as log:
        back = list(log)
    assert len(back) == 10
    for s in back:
        expected = odometry(s.stamp)
        assert s.odometry.x == pytest.approx(expected.x, abs=1e-6) and s.odometry.theta == pytest.approx(expected.theta, abs=1e-6)


def test_an_old_recording_is_kept(tmp_path, scans):
    (tmp_path / "recording.clf").write_text("# an earlier session\n")
    with SickEmulator(scans[:3], speed=0) as emu:
        run_session(emu, "sick", tmp_path, config(), max_scans=3, log=lambda m: None)
    kept = [p for p in tmp_path.glob("recording-*.clf")]
    assert len(kept) == 1 and kept[0].read_text() == "# an earlier session\n"


def test_a_live_folder_is_a_run_folder_that_readers_check(tmp_path, scans):
    """Live writes through the run's writer: a run id in config.yaml and
    run.json, and the manifest by which a file of another run is refused,
    in every snapshot (inline here, so the callback sees a whole one) and at the end."""
    from objectmap.eval.runfiles import read_tracks
    from objectmap.runfolder import RunFolderError, is_run_folder
    from objectmap.runfolder.reader import run_file
    from objectmap.viz.run_folder import RunFolder

    run = tmp_path / "run.json"
    mid = []

    def look(reading, result):
        info = json.loads(run.read_text()) if run.exists() else {}
        if info.get("status") == "running":
            mid.append((info["run_id"], len(read_tracks(run_file(tmp_path, "tracks.jsonl")).stamps)))
        time.sleep(0.01)  # 12 scans outlast the snapshot period however fast the machine

    cfg = config("experimental.live.snapshot_in_child=false", "live.snapshot_period_s=0.05")
    with SickEmulator(scans[:12], speed=0) as emu:
        _, summary = run_session(emu, "sick", tmp_path, cfg, max_scans=12, on_result=look,
                                 log=lambda m: None)
    assert summary.status == "ok" and mid
    info = json.loads(run.read_text())
    run_id = info["run_id"]
    assert run_id and {i for i, _ in mid} == {run_id} and max(n for _, n in mid) <= 12
    assert (tmp_path / "config.yaml").read_text().startswith(f"# run_id: {run_id}\n") and is_run_folder(tmp_path)
    assert "recording.clf" in info["outputs"] and "recording.clf" not in info["files"]  # it grows while live runs
    assert {"tracks.jsonl", "trajectory.tum", "scene.json", "config.yaml"} <= set(info["files"])
    assert len(read_tracks(run_file(tmp_path, "tracks.jsonl")).stamps) == 12
    assert len(RunFolder(tmp_path).frames) == 12
    tracks = tmp_path / "tracks.jsonl"
    tracks.write_text(tracks.read_text() + tracks.read_text().splitlines()[-1] + "\n")  # as if from another run
    with pytest.raises(RunFolderError, match="refusing to mix runs"):
        run_file(tmp_path, "tracks.jsonl")
    with pytest.raises(RunFolderError, match="refusing to mix runs"):
        RunFolder(tmp_path)


def _wait_for(predicate, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def test_sigterm_mid_run_leaves_complete_outputs_that_replay_offline(tmp_path, scans):
    log = tmp_path / "head.clf"
    write_carmen(log, load_scans(DATA / "mit-csail-head.clf.gz")[:80])
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    link, out = tmp_path / "laser", tmp_path / "live"
    emulate = subprocess.Popen(
        [sys.executable, "-m", "objectmap", "emulate", "--sensor", "sick", str(log), "--hz", "15", "--link", str(link),
         "--json", str(tmp_path / "sent.json")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )
    live = None
    try:
        assert emulate.stdout.readline().strip() == str(link)  # the path it serves comes first
        live = subprocess.Popen(
            [sys.executable, "-m", "objectmap", "live", "--sensor", "sick", "--port", str(link), "--out", str(out),
             "--set", "experimental.live.skip_stale=false", "--set", "live.snapshot_period_s=0.5", "--set", STEADY[0]],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )

        def running():
            try:
                run = json.loads((out / "run.json").read_text())
            except (OSError, ValueError):
                return False
            return run["status"] == "running" and run["live"]["processed"] >= 10

        _wait_for(running, 60, "live to process 10 scans")
        live.send_signal(signal.SIGTERM)
        stdout, stderr = live.communicate(timeout=60)
        assert live.returncode == 0, stderr
    finally:
        for proc in (live, emulate):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=10)
        if emulate.stdout:
            emulate.stdout.close()
        if emulate.stderr:
            emulate.stderr.close()
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "ok" and run["stopped_by"] == "SIGTERM"
    recorded = run["live"]["recorded"]
    assert recorded == run["live"]["processed"] == run["counts"]["scans"] >= 10
    assert "SIGTERM" in stderr and f"{recorded} scans recorded" in stdout
    check_outputs(out, recorded, recorded)
    sent = json.loads((tmp_path / "sent.json").read_text())
    assert sent["scans_sent"] >= recorded  # the emulator may have sent one more as live stopped
    # offline, the recording gives the same scans and the same trajectory
    assert main(["run", str(out / "recording.clf"), "--out", str(tmp_path / "replay"), "--quiet",
                 "--set", "output.progress=false", "--set", STEADY[0]]) == 0
    a_stamps, a = read_tum(out / "trajectory.tum")
    b_stamps, b = read_tum(tmp_path / "replay" / "trajectory.tum")
    assert len(b_stamps) == recorded
    assert np.array_equal(a_stamps, b_stamps) and np.allclose(a, b, atol=1e-9)


def test_cli_errors_name_the_port_or_the_fault(tmp_path, capsys):
    assert main(["live", "--sensor", "sick", "--port", str(tmp_path / "ttyUSB9"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"objectmap: error: {tmp_path / 'ttyUSB9'}: no such device" in err
    assert not (tmp_path / "o").exists()  # nothing is written before the sensor answers
    assert main(["emulate", "--sensor", "sick", str(DATA / "mit-csail-head.clf.gz"), "--faults", "stall=3"]) == 2
    assert "--faults 'stall=3': expected stall=SECONDS@SCAN" in capsys.readouterr().err
    assert main(["emulate", "--sensor", "sick", str(DATA / "general_tracking_moving_head.bag")]) == 2
    assert "--sensor hokuyo" in capsys.readouterr().err  # 768 beams over 270° is no LMS2xx


@pytest.mark.parametrize("command", ["live", "emulate"])
def test_help_has_an_example(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0 and "example:" in capsys.readouterr().out
