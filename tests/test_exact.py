"""Host maths with CPU-independent bits (geometry/exact.py): accurate, and built only from
elementwise IEEE operations (what makes them the same on every CPU is tested under QEMU in
test_portable.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from test_portable import ROOT

from pbf_cli.geometry.exact import apply, closed_surface, compose, dot_rows, norm_rows, sin_cos


def test_sin_cos_is_within_an_ulp_of_the_library_over_many_turns():
    a = np.linspace(-40.0, 40.0, 400_001)
    s, c = sin_cos(a)
    assert np.abs(s - np.sin(a)).max() <= 2.3e-16 and np.abs(c - np.cos(a)).max() <= 2.3e-16
    assert sin_cos(math.radians(30.0)) == pytest.approx((0.5, math.sqrt(3) / 2), abs=2.3e-16)
    assert sin_cos(0.0) == (0.0, 1.0) and isinstance(sin_cos(1.0)[0], float)


def test_products_equal_numpys_to_rounding():
    rng = np.random.default_rng(3)
    x, r, q = rng.normal(size=(50, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    np.testing.assert_allclose(apply(x, r), x @ r.T, rtol=0, atol=1e-14)
    np.testing.assert_allclose(compose(r, q), r @ q, rtol=0, atol=1e-14)
    np.testing.assert_allclose(dot_rows(x, x), (x * x).sum(axis=1), rtol=1e-15)
    np.testing.assert_allclose(norm_rows(x), np.linalg.norm(x, axis=1), rtol=1e-15)


def test_closed_surface_reads_topology_not_tolerances():
    rock = trimesh.load(ROOT / "configs" / "meshes" / "rock.ply", process=False)
    faces, vertices = np.asarray(rock.faces), np.asarray(rock.vertices)
    assert closed_surface(faces, vertices)
    assert not closed_surface(faces[:-1], vertices)  # a hole
    flipped = faces.copy()
    flipped[0] = flipped[0, ::-1]
    assert not closed_surface(flipped, vertices)  # one triangle wound the other way
    # the same surface with every triangle's corners duplicated is still closed
    soup = vertices[faces].reshape(-1, 3)
    assert closed_surface(np.arange(len(soup)).reshape(-1, 3), soup)
