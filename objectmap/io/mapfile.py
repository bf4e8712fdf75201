"""Occupancy maps in ROS map_server format: ``map.pgm`` + ``map.yaml``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from objectmap.io.atomic import atomic_open, write_text


def write_map(
    folder: str | Path,
    image: np.ndarray,
    *,
    resolution: float,
    origin: tuple[float, float],
    occupied_thresh: float,
    free_thresh: float,
    name: str = "map",
) -> tuple[Path, Path]:
    """Write ``image`` (uint8, row 0 = top = max y; 0 occupied, 254 free,
    205 unknown) as a binary PGM and its YAML with ``negate: 0``."""
    folder = Path(folder)
    image = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = image.shape
    pgm = folder / f"{name}.pgm"
    with atomic_open(pgm, "wb") as fh:  # the raster as it is, not joined to the header in a copy
        fh.write(f"P5\n# objectmap occupancy grid\n{w} {h}\n255\n".encode())
        fh.write(image.reshape(-1).data)
    meta = {
        "image": pgm.name,
        "resolution": float(resolution),
        # The origin is a whole number of cells; round off the float noise of that product.
        "origin": [round(float(origin[0]), 9), round(float(origin[1]), 9), 0.0],
        "negate": 0,
        "occupied_thresh": float(occupied_thresh),
        "free_thresh": float(free_thresh),
        "mode": "trinary",
    }
    yml = folder / f"{name}.yaml"
    write_text(yml, yaml.safe_dump(meta, sort_keys=False))
    return pgm, yml


def read_pgm(path: str | Path) -> np.ndarray:
    """Read a binary (P5) PGM written by :func:`write_map`."""
    data = Path(path).read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end : end + 1].isspace():
            end += 1
        tokens.append(data[pos:end])
        pos = end
    if tokens[0] != b"P5":
        raise ValueError(f"{path}: not a binary PGM")
    w, h = int(tokens[1]), int(tokens[2])
    return np.frombuffer(data[pos + 1 : pos + 1 + w * h], dtype=np.uint8).reshape(h, w)
