"""A run's saved state: what it takes to continue mapping or to localize later.

Two files in the run folder (docs/state-format.md): ``state.npz``, plain
numeric arrays (numpy's npz, read with ``allow_pickle=False``), and
``state.json``, the manifest: format name and version, the sha256 and size
of ``state.npz``, the name, dtype and shape of every array, and what the
state holds in numbers. Both are written atomically, the npz first, so a
manifest never names arrays that are not there. A state of another version,
or one whose npz does not match its manifest, is refused with a
:class:`StateError` naming the file.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from objectmap.errors import InputError
from objectmap.io.atomic import atomic_open, write_json

FORMAT = "objectmap-state"
VERSION = 2
#: Versions this objectmap reads: 1 saved the grid's cells as dense arrays, 2 by tiles (docs/state-format.md).
READABLE = (1, 2)
ARRAYS = "state.npz"
MANIFEST = "state.json"


class StateError(InputError):
    """A saved state that is missing, damaged, or of another format version."""

    def __init__(self, path: str | Path, what: str) -> None:
        self.path = str(path)
        super().__init__(f"{path}: {what}")


@dataclass(frozen=True, eq=False)
class Parts:
    """A 1-D array saved from its parts without joining them: every grid record's entries, hundreds of MB
    on a campus-sized map, would otherwise be held twice at the end of the run. ``np.asarray`` joins them
    for a caller that needs one array."""

    parts: tuple[np.ndarray, ...]
    dtype: np.dtype

    @property
    def shape(self) -> tuple[int]:
        return (sum(len(p) for p in self.parts),)

    def __len__(self) -> int:
        return self.shape[0]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        joined = np.concatenate(self.parts).astype(self.dtype, copy=False) if self.parts else np.empty(0, self.dtype)
        return joined if dtype is None else joined.astype(dtype, copy=False)


def _write_npz(fh, arrays: dict) -> None:
    """What ``np.savez_compressed`` writes, straight into ``fh`` rather than through a copy of the whole
    archive in memory, at zlib's fastest level (the grid is mostly zeros: the default level takes three
    times as long for a fifth fewer bytes); :class:`Parts` are written part by part."""
    with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                if isinstance(a, Parts):
                    header = {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False, "shape": a.shape}
                    np.lib.format.write_array_header_1_0(member, header)
                    for part in a.parts:
                        member.write(np.ascontiguousarray(part, dtype=a.dtype).data.cast("B"))
                else:
                    np.lib.format.write_array(member, np.asanyarray(a), allow_pickle=False)


@dataclass(frozen=True, eq=False)
class SavedState:
    """A loaded state: its arrays (:meth:`objectmap.slam.mapping.Slam.state_arrays`) and its manifest."""

    folder: Path
    arrays: dict[str, np.ndarray]
    manifest: dict

    @property
    def resolution(self) -> float:
        return float(self.arrays["grid_resolution"])


def save_state(arrays: dict[str, np.ndarray], folder: str | Path, *, summary: dict | None = None,
               categories: dict | None = None, objects: dict | None = None) -> list[str]:
    """Write ``state.npz`` and ``state.json`` into ``folder`` (``categories``: the category library's
    own JSON, :meth:`objectmap.objects.categorization.CategoryLibrary.to_json`; ``objects``: the object
    library's, :func:`objectmap.objects.changes.library_json`); returns their names."""
    folder = Path(folder)
    digest = hashlib.sha256()
    with atomic_open(folder / ARRAYS, "w+b") as fh:
        _write_npz(fh, arrays)
        fh.flush()
        fh.seek(0)
        while chunk := fh.read(1 << 20):
            digest.update(chunk)
        size = fh.tell()
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "arrays_file": ARRAYS,
        "bytes": size,
        "sha256": digest.hexdigest(),
        "arrays": {k: {"dtype": str(v.dtype), "shape": list(v.shape)} for k, v in arrays.items()},
        "summary": summary or {},
        "categories": categories,
        "objects": objects,
    }
    write_json(folder / MANIFEST, manifest)
    return [ARRAYS, MANIFEST]


def has_state(folder: str | Path) -> bool:
    return (Path(folder) / MANIFEST).is_file()


def _read(path: Path, missing: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise StateError(path, missing) from None
    except OSError as exc:
        raise StateError(path, f"cannot read: {exc.strerror or exc}") from None


def load_state(folder: str | Path, required: tuple[str, ...] = ()) -> SavedState:
    """Read and check a saved state; ``required`` names arrays that must be there."""
    folder = Path(folder)
    mpath, apath = folder / MANIFEST, folder / ARRAYS
    raw = _read(mpath, "no saved state here (a run of this version writes state.json and state.npz)")
    try:
        manifest = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise StateError(mpath, f"damaged: not JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise StateError(mpath, f"not an objectmap state (expected \"format\": \"{FORMAT}\")")
    version = manifest.get("version")
    if version not in READABLE or isinstance(version, bool):
        raise StateError(mpath, f"state format version {version!r}; this objectmap reads versions "
                                f"{', '.join(map(str, READABLE))} (re-run the log with this version to make a state it can read)")
    specs = manifest.get("arrays")
    if not isinstance(specs, dict) or not isinstance(manifest.get("sha256"), str):
        raise StateError(mpath, "damaged: no \"arrays\" or \"sha256\" entry")
    data = _read(apath, "missing (state.json names it)")
    if len(data) != manifest.get("bytes") or hashlib.sha256(data).hexdigest() != manifest["sha256"]:
        raise StateError(apath, "damaged: its size or sha256 differ from what state.json records")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise StateError(apath, f"damaged: cannot read the arrays ({exc})") from None
    for name, spec in specs.items():
        a = arrays.get(name)
        if a is None or not isinstance(spec, dict) or str(a.dtype) != spec.get("dtype") or list(a.shape) != spec.get("shape"):
            raise StateError(apath, f"array {name!r} is missing or not the dtype and shape state.json records")
    missing = [k for k in required if k not in arrays]
    if missing:
        raise StateError(apath, f"lacks the arrays {', '.join(missing)}")
    return SavedState(folder, arrays, manifest)
