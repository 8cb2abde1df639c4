"""The analytic constraint kinds (docs/paper.md, section 5): each kind's fields and geometric checks,
with errors that name the path, and the Bezier curve's distance (section 5.4)."""

import numpy as np
import pytest

import metadeform as md


# the checks of each kind's own fields (the common ones, potentials and metrics are in test_spec.py)
@pytest.mark.parametrize(
    "spec, match",
    [
        (
            {
                "constraints": [
                    {"kind": "point", "center": [0, 0, 0], "radius": 1.0, "offset": [0, 0, 0.1], "radii": [1, 1, 1]}
                ]
            },
            r"constraints\[0\]: give either 'radius' or 'radii', not both",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "point",
                        "center": [0, 0, 0],
                        "radius": 1.0,
                        "offset": [0, 0, 0.1],
                        "rotation": np.eye(3).tolist(),
                    }
                ]
            },
            r"constraints\[0\]\.rotation: only allowed with 'radii'",
        ),
        (
            {"constraints": [{"kind": "point", "center": [0, 0, 0], "radii": [1, 0, 1], "offset": [0, 0, 1]}]},
            r"constraints\[0\]\.radii: each must be > 0",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "point",
                        "center": [0, 0, 0],
                        "radii": [1, 1, 1],
                        "offset": [0, 0, 1],
                        "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 2]],
                    }
                ]
            },
            r"constraints\[0\]\.rotation: must be a rotation",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "box",
                        "center": [0, 0, 0],
                        "half_extents": [1, 1, 1],
                        "radius": 1,
                        "offset": [0, 0, 1],
                        "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
                    }
                ]
            },
            r"constraints\[0\]\.rotation: must be a rotation, got a reflection",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "sphere",
                        "center": [0, 0, 0],
                        "sphere_radius": 1,
                        "radius": 1,
                        "offset": [0, 0, 1],
                        "metric": "manhattan",
                    }
                ]
            },
            r"constraints\[0\]\.metric: kind 'sphere' supports only the euclidean metric",
        ),
        (
            {
                "constraints": [
                    {"kind": "segment", "start": [0, 0, 0], "end": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}
                ]
            },
            r"constraints\[0\] \(segment\): start and end must differ \(zero-length segment\)",
        ),
        (
            {"constraints": [{"kind": "segment", "start": [0, 0, 0], "radius": 1, "offset": [0, 0, 1]}]},
            r"constraints\[0\]\.end: is required for kind 'segment'",
        ),
        (
            {"constraints": [{"kind": "polyline", "points": [[0, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
            r"constraints\[0\]\.points: needs at least 2 points, got 1",
        ),
        (
            {
                "constraints": [
                    {"kind": "polyline", "points": [[0, 0, 0], [1, 0, 0], [1, 0, 0]], "radius": 1, "offset": [0, 0, 1]}
                ]
            },
            r"constraints\[0\] \(polyline\): points 1 and 2 coincide",
        ),
        (
            {"constraints": [{"kind": "bezier", "control_points": [[0, 0, 0]], "radius": 1, "offset": [0, 0, 1]}]},
            r"constraints\[0\]\.control_points: needs at least 2 points, got 1",
        ),
        (
            {"constraints": [{"kind": "bezier", "control_points": [[1, 1, 1]] * 3, "radius": 1, "offset": [0, 0, 1]}]},
            r"constraints\[0\] \(bezier\): all control points coincide",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "polygon",
                        "vertices": [[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3]],
                        "radius": 1,
                        "offset": [0, 0, 1],
                    }
                ]
            },
            r"constraints\[0\] \(polygon\): vertices are collinear",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "polygon",
                        "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 1]],
                        "radius": 1,
                        "offset": [0, 0, 1],
                    }
                ]
            },
            r"constraints\[0\] \(polygon\): vertices are not coplanar",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "triangle",
                        "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                        "radius": 1,
                        "offset": [0, 0, 1],
                    }
                ]
            },
            r"constraints\[0\] \(triangle\): vertices are collinear",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "triangle",
                        "vertices": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0]],
                        "radius": 1,
                        "offset": [0, 0, 1],
                    }
                ]
            },
            r"constraints\[0\]\.vertices: expected 3 points, got 4",
        ),
        (
            {
                "constraints": [
                    {"kind": "sphere", "center": [0, 0, 0], "sphere_radius": -1, "radius": 1, "offset": [0, 0, 1]}
                ]
            },
            r"constraints\[0\]\.sphere_radius: must be >= 0, got -1",
        ),
        (
            {
                "constraints": [
                    {"kind": "box", "center": [0, 0, 0], "half_extents": [1, -1, 1], "radius": 1, "offset": [0, 0, 1]}
                ]
            },
            r"constraints\[0\]\.half_extents: each must be >= 0",
        ),
        (
            {
                "constraints": [
                    {
                        "kind": "capsule",
                        "start": [0, 0, 0],
                        "end": [0, 0, 0],
                        "capsule_radius": 1,
                        "radius": 1,
                        "offset": [0, 0, 1],
                    }
                ]
            },
            r"constraints\[0\] \(capsule\): start and end must differ",
        ),
    ],
)
def test_kind_checks_name_the_path(spec, match):
    with pytest.raises(md.SpecError, match=match):
        md.Deformer.from_spec(spec)


@pytest.mark.parametrize("at", [0.0, 8517.0, 2.5e6])
@pytest.mark.parametrize("size", [5e-4, 1.0])
def test_a_flat_polygon_far_from_the_origin_is_coplanar(at, size):
    """An exactly planar polygon (z = at for every vertex, tilted copies too) is a polygon wherever
    it lies: Newell's normal is taken about the centroid, and the coplanarity tolerance counts
    the rounding of the coordinates."""
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float) * size
    from metadeform.transform import rotation_matrix

    for tilt in (np.eye(3), rotation_matrix([1, 1, 0], 0.3)):
        v = square @ tilt.T + at
        d = md.Deformer([md.Polygon(vertices=v, radius=2 * size, offset=[0, 0, size / 10])])
        center = v.mean(axis=0, keepdims=True)
        assert np.allclose(d(center) - center, [[0, 0, size / 10]], rtol=0, atol=1e-9 * (1 + at))


def test_api_errors_name_the_class():
    with pytest.raises(md.SpecError, match=r"^Segment\.radius: must be > 0, got -1$"):
        md.Segment(start=[0, 0, 0], end=[1, 0, 0], radius=-1, offset=[0, 0, 1])
    with pytest.raises(md.SpecError, match=r"^Point\.center: is required$"):
        md.Point(radius=1, offset=[0, 0, 1])


@pytest.mark.parametrize("degree", [1, 2, 3, 4, 5, 8])
@pytest.mark.slow
def test_bezier_distance_against_dense_sampling(degree):
    rng = np.random.default_rng(degree)
    ctrl = rng.uniform(-1, 1, (degree + 1, 3))
    R = 5.0
    c = md.Bezier(control_points=ctrl, radius=R, offset=[1, 0, 0], potential="linear")
    pts = rng.uniform(-1.5, 1.5, (300, 3))
    r = (1 - md.Deformer([c]).displacement(pts)[:, 0]) * R  # linear potential: f = 1 - r/R
    from math import comb

    u = np.linspace(0, 1, 200001)[:, None]
    curve = sum(comb(degree, j) * u**j * (1 - u) ** (degree - j) * ctrl[j] for j in range(degree + 1))
    dense = np.array([np.sqrt(((curve - p) ** 2).sum(axis=1).min()) for p in pts])
    assert np.all(r <= dense + 1e-9)  # never above the sampled distance
    assert np.abs(r - dense).max() < 1e-6  # and equal up to the sampling's resolution


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.slow
def test_bezier_nearest_piece_first_is_exact_near_a_looping_curve(seed):
    """Points near a cubic that loops back on itself (pieces whose boxes overlap), with a radius
    that leaves most pieces out of reach: the culled search equals dense sampling (degree 3: the
    Newton refinement; degree 6: the Illinois one)."""
    rng = np.random.default_rng(100 + seed)
    from math import comb

    for ctrl in (
        np.array([[0, 0, 0], [1.2, 1.0, 0.1], [-0.2, 1.0, -0.1], [1, 0, 0]], float),
        np.array(
            [[0, 0, 0], [1.2, 1.0, 0.1], [-0.2, 1.0, -0.1], [1, 0, 0], [0.3, -0.5, 0.2], [0.8, 0.6, 0], [0, 1, 0]]
        ),
    ):
        n = len(ctrl) - 1
        R = 0.15
        c = md.Bezier(control_points=ctrl, radius=R, offset=[1, 0, 0], potential="linear")
        u = np.linspace(0, 1, 200001)[:, None]
        curve = sum(comb(n, j) * u**j * (1 - u) ** (n - j) * ctrl[j] for j in range(n + 1))
        pts = curve[rng.integers(0, len(curve), 200)] + rng.normal(scale=0.06, size=(200, 3))
        with pytest.warns(md.FoldWarning):  # a distance probe, not a deformation
            r = (1 - md.Deformer([c]).displacement(pts)[:, 0]) * R
        dense = np.array([np.sqrt(((curve - p) ** 2).sum(axis=1).min()) for p in pts])
        near = dense < R - 1e-6
        assert near.sum() > 100
        assert np.all(r[near] <= dense[near] + 1e-9)
        assert np.abs(r[near] - dense[near]).max() < 1e-6
        assert np.all(r[~near] >= R - 2e-6)
