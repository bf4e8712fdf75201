import numpy as np
import pytest

from objectmap.io import guess_format
from objectmap.io.atomic import atomic_open, write_json
from objectmap.io.errors import FormatError, LineError
from objectmap.io.mapfile import read_pgm, write_map
from objectmap.io.tum import read_tum, write_tum


def test_atomic_open_leaves_old_file_on_failure(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("good")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as fh:
            fh.write("half")
            raise RuntimeError("crash")
    assert target.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_write_json_refuses_nan_and_keeps_old(tmp_path):
    target = tmp_path / "a.json"
    write_json(target, {"a": 1})
    with pytest.raises(ValueError):
        write_json(target, {"a": float("nan")})
    assert target.read_text().startswith("{")


def test_tum_round_trip(tmp_path):
    stamps = np.array([1134864629.912345, 1134864630.1])
    poses = np.array([[1.0, 2.0, 0.5], [-3.0, 0.25, -3.0]])
    write_tum(tmp_path / "t.tum", stamps, poses)
    first = (tmp_path / "t.tum").read_text().splitlines()[0].split()
    assert first[0] == "1134864629.912345" and len(first) == 8
    s, p = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(s, stamps, atol=1e-6)
    np.testing.assert_allclose(p, poses, atol=1e-6)


def test_tum_bad_line_names_file_and_line(tmp_path):
    f = tmp_path / "t.tum"
    f.write_text("1 0 0 0 0 0 0 1\n2 0 0 0 zero 0 0 1\n")
    with pytest.raises(LineError, match=r"t\.tum:2: .*not a number"):
        read_tum(f)


def test_map_files(tmp_path):
    img = np.full((3, 4), 205, np.uint8)
    img[0, 0] = 0
    write_map(tmp_path, img, resolution=0.05, origin=(-1.0, 2.0), occupied_thresh=0.65, free_thresh=0.2)
    np.testing.assert_array_equal(read_pgm(tmp_path / "map.pgm"), img)
    import yaml

    meta = yaml.safe_load((tmp_path / "map.yaml").read_text())
    assert meta["image"] == "map.pgm" and meta["origin"] == [-1.0, 2.0, 0.0] and meta["negate"] == 0


def test_guess_format(tmp_path):
    assert guess_format(tmp_path / "x.clf") == "carmen"
    assert guess_format(tmp_path / "x.log.gz") == "carmen"
    assert guess_format(tmp_path / "x.bag") == "rosbag"
    with pytest.raises(FormatError, match="not a ROS 2 bag"):
        guess_format(tmp_path)
    (tmp_path / "metadata.yaml").write_text("x: 1")
    assert guess_format(tmp_path) == "rosbag"
    with pytest.raises(FormatError, match="no such file"):
        guess_format(tmp_path / "nothing")


def test_atomic_outputs_get_normal_permissions(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"a": 1})
        plain = tmp_path / "b.txt"
        plain.write_text("x")
    finally:
        os.umask(mask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == plain.stat().st_mode & 0o777
