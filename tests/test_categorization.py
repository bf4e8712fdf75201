"""Categorization: d' and d_C by hand, d'(V ⊂ W) = 0, online classification
(new / classified / uncertain / unknown), the filter-and-refine distances,
and the JSON library file."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from objectmap.config import CategorizationConfig
from objectmap.objects.categorization import CategoryLibrary, LibraryFileError, d_C, d_prime
from objectmap.objects.dissimilarity import PointGroups, d_D
from objectmap.objects.image import StandardImage, standard_shape_image

EPS = 0.1


def ring_image(radius, arcs=6, span_deg=180.0, keep=None):
    """A round object's image: `arcs` half-circle views at 60° steps, sampled every
    degree at the same angles for every radius (so concentric rings are exactly
    |Δr| apart point for point). `keep` selects a subset of the views."""
    snaps = []
    for k in range(arcs):
        a = np.radians(np.arange(0.0, span_deg + 1e-9, 1.0) + 360.0 * k / arcs)
        snaps.append(radius * np.column_stack((np.cos(a), np.sin(a))))
    if keep is not None:
        snaps = [snaps[k] for k in keep]
    return StandardImage(tuple(snaps), 0.0, np.zeros(2), radius)


def test_d_prime_and_d_C_by_hand():
    v1 = np.array([[0.0, 0.0], [0.1, 0.0]])
    w1 = np.array([[0.0, 0.0]])
    w2 = np.array([[0.1, 0.05]])
    # d_D(v1, w1) = (0 + min(1, 0.1/0.1)) / 2 = 0.5;  d_D(v1, w2) = (1 + 0.5) / 2 = 0.75.
    assert d_prime([v1], [w1, w2], EPS) == pytest.approx(0.5)
    # d'(W, V): d_D(w1, v1) = 0, d_D(w2, v1) = 0.05/0.1 = 0.5 ⇒ mean 0.25.
    assert d_prime([w1, w2], [v1], EPS) == pytest.approx(0.25)
    assert d_C([v1], [w1, w2], EPS) == pytest.approx(0.5)
    assert d_C([w1, w2], [v1], EPS) == pytest.approx(0.5)


def test_d_prime_of_a_subset_is_zero_but_not_the_other_way():
    rng = np.random.default_rng(0)
    W = [rng.uniform(-0.5, 0.5, (20, 2)) for _ in range(6)]
    V = [W[1], W[4]]
    assert d_prime(V, W, EPS) == 0.0
    assert d_prime(W, V, EPS) > 0.3
    assert d_C(V, W, EPS) == d_prime(W, V, EPS)
    with pytest.raises(ValueError, match="at least one snapshot"):
        d_prime([], W, EPS)


def test_concentric_rings_by_hand():
    # Matching views of rings 3 cm apart: every point is 0.03 from its twin ⇒ d_D = 0.3 = d' = d_C.
    assert d_C(ring_image(0.30), ring_image(0.33), EPS) == pytest.approx(0.3, abs=1e-9)
    assert d_C(ring_image(0.30), ring_image(0.36), EPS) == pytest.approx(0.6, abs=1e-9)


def test_online_categories_new_classified_uncertain_and_unknown():
    lib = CategoryLibrary(CategorizationConfig(delta_C=0.33), EPS)
    first = lib.classify(ring_image(0.30), complete=True, member="bin-1")
    assert (first.status, first.category, first.distances) == ("new", 0, ())
    # 6 cm bigger: 0.6 from the first (> δ_C), a category of its own.
    second = lib.classify(ring_image(0.36), complete=True, member="bin-2")
    assert second.status == "new" and second.category == 1
    assert second.distances == pytest.approx((0.6,), abs=1e-9)
    # The same size again: classified, and recorded as a member.
    again = lib.classify(ring_image(0.30), complete=True, member="bin-3")
    assert again.status == "classified" and again.category == 0 and again.distances[0] == pytest.approx(0.0)
    # In between: 0.3 from both, within δ_C of two known types ⇒ uncertain, nothing founded.
    mid = lib.classify(ring_image(0.33), complete=True, member="bin-4")
    assert mid.status == "uncertain" and mid.category is None and mid.candidates == (0, 1)
    assert mid.distances == pytest.approx((0.3, 0.3), abs=1e-9)
    # An incomplete image (two of the six views) of the small ring: d' = 0 ⇒ classified.
    part = lib.classify(ring_image(0.30, keep=[1, 2]), complete=False, member="bin-5")
    assert part.status == "classified" and part.category == 0 and part.distances[0] == pytest.approx(0.0)
    # An incomplete image of something unknown never founds a category.
    odd = lib.classify(ring_image(0.60, keep=[0]), complete=False)
    assert odd.status == "unknown" and odd.category is None and len(lib) == 2
    assert [c.members for c in lib.categories] == [("bin-1", "bin-3", "bin-5"), ("bin-2",)]


def test_the_turned_image_is_compared_too():
    # An asymmetric "L": its half-turned copy is the same object.
    a = np.column_stack((np.linspace(0, 0.6, 31), np.zeros(31)))
    b = np.column_stack((np.zeros(16), np.linspace(0, 0.3, 16)))
    img = standard_shape_image([a, b])
    lib = CategoryLibrary(epsilon_m=EPS)
    lib.add(img)
    assert lib.classify(img.flipped(), complete=True).category == 0


def test_filtered_distances_are_exact_below_delta_C_and_bounded_above():
    rng = np.random.default_rng(4)
    lib = CategoryLibrary(CategorizationConfig(delta_C=0.33), EPS)
    radii = [0.2, 0.24, 0.3, 0.45, 0.6]
    for r in radii:
        lib.add(ring_image(r))
    lib.add(StandardImage(tuple(rng.uniform(-0.3, 0.3, (15, 2)) for _ in range(4)), 0.0, np.zeros(2), 0.4))
    for probe in (ring_image(0.22), ring_image(0.32, keep=[0, 3]), ring_image(0.5)):
        for complete in (True, False):
            got = lib.distances(probe, complete)
            for c, cat in enumerate(lib.categories):
                exact = min(
                    (d_C if complete else d_prime)(turn, cat.image, EPS) for turn in (probe, probe.flipped())
                )
                if exact < 0.33 or got[c] < 0.33:
                    assert got[c] == pytest.approx(exact, abs=1e-12)
                else:
                    assert 0.33 <= got[c] <= exact + 1e-12


def test_union_bound_is_exact_on_dense_snapshots():
    # A 0.25° laser puts hundreds of instance points within ε of each library point.
    rng = np.random.default_rng(9)
    lib = CategoryLibrary(CategorizationConfig(delta_C=0.33), EPS)
    for r in (0.2, 0.35):
        lib.add(StandardImage(tuple(r * np.column_stack((np.cos(t), np.sin(t))) for t in
                                    (np.sort(rng.uniform(0, 2 * np.pi, 400)) for _ in range(5))), 0.0, np.zeros(2), r))
    probe = StandardImage(tuple(0.21 * np.column_stack((np.cos(t), np.sin(t))) + rng.normal(0, 0.01, (300, 2))
                                for t in (np.linspace(0, 2 * np.pi, 300) for _ in range(3))), 0.0, np.zeros(2), 0.21)
    bound = CategoryLibrary._union_bound(lib._lib(), PointGroups(probe.snapshots), EPS)
    union = np.concatenate(probe.snapshots)
    for c, cat in enumerate(lib.categories):
        per_snapshot = [d_D(s, union, EPS) for s in cat.image.snapshots]
        assert bound[c] == pytest.approx(np.mean(per_snapshot), abs=1e-12)


def test_library_round_trip_through_json(tmp_path):
    lib = CategoryLibrary(CategorizationConfig(), EPS)
    lib.classify(ring_image(0.30), True, member=3)
    lib.classify(ring_image(0.45), True, member=[7, 2])
    path = tmp_path / "categories.json"
    lib.save(path)
    assert sorted(os.listdir(tmp_path)) == ["categories.json"]  # no temporary left behind
    data = json.loads(path.read_text())
    assert data["format"] == "objectmap-categories" and data["version"] == 1
    back = CategoryLibrary.load(path)
    assert back.epsilon_m == EPS and len(back) == 2
    assert [c.members for c in back.categories] == [(3,), ((7, 2),)]
    probe = ring_image(0.32)
    np.testing.assert_allclose(back.distances(probe, True), lib.distances(probe, True), atol=1e-4)
    # Saving what was loaded reproduces the file.
    back.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda d: d.update(version=99), "version"),
        (lambda d: d.update(format="something-else"), "format"),
        (lambda d: d.pop("categories"), "categories"),
        (lambda d: d["categories"][0].update(id=5), r"categories\[0\]\.id"),
        (lambda d: d["categories"][1].update(rotation_rad="left"), r"categories\[1\]\.rotation_rad"),
        (lambda d: d["categories"][0].update(translation=[1.0]), r"categories\[0\]\.translation"),
        (lambda d: d["categories"][1]["snapshots"].__setitem__(2, [[0.0, 1.0, 2.0]]),
         r"categories\[1\]\.snapshots\[2\]"),
        (lambda d: d["categories"][0].update(snapshots=[]), r"categories\[0\]\.snapshots"),
    ],
)
def test_malformed_library_file_names_the_file_and_the_field(tmp_path, mutate, field):
    lib = CategoryLibrary(epsilon_m=EPS)
    lib.add(ring_image(0.3))
    lib.add(ring_image(0.5))
    data = lib.to_json()
    mutate(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(LibraryFileError, match=rf"bad\.json: {field}"):
        CategoryLibrary.load(path)


def test_unreadable_or_non_json_library_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "objectmap-categories",')
    with pytest.raises(LibraryFileError, match=r"broken\.json: line 1: not valid JSON"):
        CategoryLibrary.load(path)
    with pytest.raises(LibraryFileError, match="cannot read"):
        CategoryLibrary.load(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="epsilon_m"):
        CategoryLibrary(epsilon_m=0.0)
    assert math.isfinite(CategoryLibrary().epsilon_m)
