"""The run folder: which files it holds, and the checks that keep two runs apart.

``objectmap run``, ``live`` and ``sweep`` write a run folder (through
:func:`prepare_out` and :mod:`objectmap.runfolder.writer`, the one writer);
``eval``, ``report``, ``export`` and ``sweep`` read it (through
:mod:`objectmap.runfolder.reader`, the one reader, and :func:`checked_file`).
Every problem with a folder is one :class:`RunFolderError`.

Two runs never mix. Before a run writes, :func:`prepare_out` refuses a
non-empty folder that is not a run folder, removes the outputs of the run
that was there before (and the files derived from them: eval, report,
export), and removes temporary files a killed writer left. ``run.json``
records the run's id and, per output, its size and modification time;
a reader refuses a file that does not match (copied in from another run,
or rewritten since).

This module imports only the standard library (numpy when reading labels),
and :mod:`~objectmap.runfolder.reader` not much more, so readers do not pull
in the pipeline and GTSAM.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from objectmap.errors import InputError, check_output_folder, check_outputs_apart
from objectmap.userfile import ListOf, MapOf, Required, load_json_file

#: What a run writes (README, "Outputs of a run").
OUTPUTS = (
    "trajectory.tum", "map.pgm", "map.yaml", "graph.g2o", "tracks.jsonl", "scene.json", "objects.json",
    "categories.json", "changes.json", "labels.npz", "config.yaml", "run.json", "state.npz", "state.json",
)
#: Outputs a configuration can turn off, and the key that does.
SWITCHES = {
    "map.pgm": "output.map", "map.yaml": "output.map", "graph.g2o": "output.graph",
    "tracks.jsonl": "output.tracks", "labels.npz": "output.reading_labels",
    "scene.json": "objects.enabled", "objects.json": "objects.enabled", "categories.json": "objects.enabled",
}
#: Made from a run's outputs afterwards (eval, report, export); stale once the run is replaced.
DERIVED = ("eval.md", "eval.csv", "eval.json", "report.html", "export.mcap", "export.bag")
DERIVED_FOLDERS = ("export_ros2",)
#: ``objectmap live`` keeps its recordings (``recording.clf``, set aside as ``recording-<time>.clf``).
KEPT_PREFIXES = ("recording",)


class RunFolderError(InputError):
    """A run folder that lacks a file, holds one that is not what a run writes,
    or mixes files of two runs; or an --out that cannot be a run folder."""


def new_run_id() -> str:
    return time.strftime("%Y%m%dT%H%M%S") + "-" + uuid.uuid4().hex[:8]


def is_run_folder(path: Path) -> bool:
    """A folder a run wrote: it has run.json, or (a run killed before writing
    it) a config.yaml tagged with a run id."""
    if (path / "run.json").is_file():
        return True
    try:
        with open(path / "config.yaml", "rb") as fh:
            return fh.read(10) == b"# run_id: "
    except OSError:
        return False


def _is_temp(name: str) -> bool:
    return name.startswith(".") and name.endswith(".tmp")


# ---------------------------------------------------------------- the lock
#: Held (flock) by the process writing a run folder; it holds that process's id while it does.
LOCK = ".objectmap.lock"
_held: dict[str, int] = {}  # folders this process holds, by real path: nested holds are one


@contextlib.contextmanager
def locked(folder: str | Path, *, name: str = LOCK, what: str = "run", error: type[Exception] | None = None,
           say=None) -> Iterator[None]:
    """Hold ``folder``'s lock while the block runs: a second process that asks
    for it is refused at once (``error``, a :class:`RunFolderError` unless
    given, naming the folder and the holder). The lock is an ``flock`` on a
    hidden file in the folder, so the system releases it when its holder dies;
    a lock file that still names a process is a dead holder's, taken over with
    a line saying so (``say``, default stderr)."""
    import fcntl

    folder = Path(folder)
    key = os.path.realpath(folder / name)
    if key in _held:  # this process holds it already (a run inside a command that locked)
        _held[key] += 1
        try:
            yield
        finally:
            _held[key] -= 1
        return
    error = error or RunFolderError
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode("utf-8", "replace").strip() or "another process"
            os.close(fd)
            raise error(f"{folder}: another {what} ({holder}) is writing this folder; wait for it to end, "
                        "or give another folder") from None
        try:
            if os.fstat(fd).st_ino == os.stat(path).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)  # its holder removed it as we opened it: lock the file that is there now
    try:
        stale = os.pread(fd, 200, 0).decode("utf-8", "replace").strip()
        if stale:
            (say or _stderr)(f"objectmap: {folder}: taking over the lock of {stale}, which is no longer running "
                             "(it was killed or crashed)")
        me = f"process {os.getpid()} on {platform.node() or 'this host'}, since {time.strftime('%Y-%m-%d %H:%M:%S')}"
        os.ftruncate(fd, 0)
        os.pwrite(fd, me.encode(), 0)
        _held[key] = 1
        try:
            yield
        finally:
            del _held[key]
            with contextlib.suppress(OSError):
                os.unlink(path)  # released cleanly (before the close): nothing to take over
                if created and not os.listdir(folder):
                    os.rmdir(folder)  # a command that failed before writing leaves no folder behind
    finally:
        os.close(fd)


def _stderr(text: str) -> None:
    import sys

    print(text, file=sys.stderr, flush=True)


def remove_temp_files(out: Path) -> None:
    """Remove the hidden temporary files of writers in ``out`` (a run that
    failed or was interrupted: nothing else writes there meanwhile)."""
    try:
        for p in Path(out).iterdir():
            if _is_temp(p.name):
                p.unlink(missing_ok=True)
    except OSError:
        pass  # cleaning up must not hide why the run stopped


def _ours(name: str, allow: tuple[str, ...]) -> bool:
    return (name in OUTPUTS or name in DERIVED or name in DERIVED_FOLDERS or name in allow or _is_temp(name)
            or name == LOCK or name.startswith(KEPT_PREFIXES))


def prepare_out(out: str | Path, *, allow: tuple[str, ...] = (), check_only: bool = False,
                reads: tuple[tuple[str, str | Path], ...] = (), keep: tuple[str | Path, ...] = ()) -> Path:
    """Make ``out`` ready for a new run and return it.

    Refuses an empty path, a path that cannot be a folder, and a non-empty
    folder that is not a run folder (entries named in ``allow`` excepted, e.g.
    the demo's ``sim``) or, in a run folder, named like a run's files; and an
    ``out`` that would destroy one of the ``reads``, ``(what, path)`` of the
    files the run reads (a log inside it under an output's name, or ``out``
    inside a ROS 2 bag's folder). Unless ``check_only``, it then creates the
    folder and removes the previous run's outputs, what was derived from them,
    and stale temporary files; files in ``keep`` stay (a ``--categories``
    library kept there, which only a finished run replaces)."""
    out = check_output_folder(out, "--out folder")
    check_outputs_apart([("--out folder", out, "folder")],
                        [(what, p, "tree" if Path(p).is_dir() else "file") for what, p in reads],
                        cleaned=OUTPUTS + DERIVED)
    if out.is_dir():
        try:
            names = [p.name for p in out.iterdir()]
        except OSError as exc:
            raise RunFolderError(f"{out}: cannot list the --out folder: {exc.strerror or exc}") from None
        run = is_run_folder(out)
        foreign = sorted(n for n in names if not (_ours(n, allow) if run else _is_temp(n) or n in allow or n == LOCK))
        if foreign:
            shown = ", ".join(foreign[:5]) + (" ..." if len(foreign) > 5 else "")
            what = ("a run folder that also holds files no run writes" if run
                    else "not empty and not a run folder")
            raise RunFolderError(
                f"{out}: {what} (holds {shown}); give a new or empty folder for --out, "
                "so that no file of yours is overwritten or mixed with a run's")
    if check_only:
        return out
    out.mkdir(parents=True, exist_ok=True)
    kept = {os.path.realpath(k) for k in keep}
    for name in os.listdir(out):
        p = out / name
        if os.path.realpath(p) in kept:
            continue
        if name in OUTPUTS or name in DERIVED or _is_temp(name):
            p.unlink(missing_ok=True) if not p.is_dir() or p.is_symlink() else None
        elif name in DERIVED_FOLDERS and p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
    return out


def manifest(out: Path, names: list[str]) -> dict[str, dict]:
    """Per output file its size and modification time, as ``run.json`` records them."""
    files = {}
    for name in names:
        try:
            st = (out / name).stat()
        except OSError:
            continue
        files[name] = {"bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
    return files


#: The types of ``run.json`` (written by :func:`objectmap.runfolder.writer.write_record`
#: for ``objectmap run`` and ``objectmap live``); readers rely on them, so a hand-edited file is refused
#: field by field instead of failing in a division or a format string.
_NUMBER = (int, float)
RUN_JSON = {
    "status": Required(str),
    "run_id": str,
    "versions": MapOf(str),
    "config_hash": str,
    "input": (None, {"path": str, "sha256": (str, None), "sensor": (str, None), "port": (str, None),
                     "recording": (str, None)}),
    "started": str,
    "command": ListOf(str),
    "error": str,
    "counts": MapOf(_NUMBER),
    "seconds": {"wall": (float, None), "data": (float, None)},
    "stage_seconds": MapOf(float),
    "realtime_factor": (float, None),
    "memory": {"peak_rss_mb": (float, None), "grid_cells": int, "grid_cells_stored": int, "grid_record_entries": int},
    "skipped_lines": int,
    "warnings": ListOf(str),
    "input_quality": dict,
    "outputs": ListOf(str),
    "files": MapOf({"bytes": Required(int), "mtime_ns": Required(int)}),
    "live": dict,
    "sensor": dict,
    "sweep": dict,
}


def read_run_json(folder: str | Path) -> dict:
    """``folder/run.json``, bounded and checked against :data:`RUN_JSON`
    (a :class:`RunFolderError` naming the file and the field otherwise)."""
    data = load_json_file(Path(folder) / "run.json", RunFolderError, "run record (run.json)", schema=RUN_JSON,
                          max_bytes=RUN_JSON_MAX_BYTES)
    return data  # type: ignore[return-value]


#: run.json holds counts, times and at most 20 warnings: kilobytes.
RUN_JSON_MAX_BYTES = 4 << 20


def read_manifest(folder: Path) -> dict | None:
    """``run.json``'s record of the files its run wrote (None when the folder
    has no readable run.json or predates the record)."""
    try:
        info = read_run_json(folder)
    except RunFolderError:
        return None  # reported when run.json itself is read
    return info.get("files")


def why_missing(folder: str | Path, name: str) -> str:
    """Why the run of ``folder`` has no ``name``: its run failed, or its
    configuration turned that output off (read from its config.yaml)."""
    folder = Path(folder)
    if not (folder / "run.json").is_file():
        return (f"{folder} has no run.json either: not a folder written by `objectmap run`, or its run was killed "
                "before it ended")
    info = read_run_json(folder)
    if info["status"] != "ok":
        return f"its run ended with status {info['status']!r}" + (f" ({info['error']})" if info.get("error") else "")
    switch = SWITCHES.get(name)
    if switch is not None:
        try:
            node = _read_config_tree(folder / "config.yaml")
            for part in switch.split("."):
                node = node[part]
        except (InputError, KeyError, TypeError):
            node = None
        if node is False:
            return f"the run was made with {switch}=false, which turns it off; re-run with {switch}=true"
    return "the run finished but did not write it: copied without it, or deleted since"


def _read_config_tree(path: Path) -> dict:
    from objectmap.userfile import load_yaml_file

    data = load_yaml_file(path, RunFolderError, "run's configuration")
    return data if isinstance(data, dict) else {}


def checked_file(folder: Path, name: str, files: dict | None) -> Path:
    """``folder/name`` after checking it is the file the folder's run wrote:
    ``files`` is ``run.json``'s manifest (None for runs that predate it)."""
    path = folder / name
    if not files or name not in files or not isinstance(files[name], dict):
        return path
    want = files[name]
    try:
        st = path.stat()
    except OSError:
        return path  # the caller reports the missing file
    if st.st_size != want.get("bytes") or st.st_mtime_ns != want.get("mtime_ns"):
        raise RunFolderError(
            f"{path}: not the file the run of {folder / 'run.json'} wrote (size or time differ: copied from another "
            "run, or rewritten since); refusing to mix runs; re-run into a new folder")
    return path


def file_checksum(path: str | Path) -> str:
    """sha256 of a file, or of a folder's files in name order (ROS 2 bags)."""
    path = Path(path)
    digest = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        with f.open("rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def read_labels(path: str | Path):
    """``(stamps, [labels of scan i])`` from a run's ``labels.npz`` (see
    :class:`objectmap.runfolder.writer.LabelsWriter`)."""
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        labels, offsets, stamps = z["labels"], z["offsets"], z["stamps"]
    return stamps, [labels[a:b] for a, b in zip(offsets[:-1], offsets[1:])]
