"""The 50-digit oracle (reference.exact) against closed forms, and the stability
harness (reference.stability) against small float reference implementations.

Every closed form here is derived by hand in the comment next to it; the oracle
must reproduce it to 40 digits (curved primitives) or exactly (linear ones).
"""

import json
import math
from fractions import Fraction

import mpmath
import numpy as np
import pytest

from raycheck.reference import exact as X
from raycheck.reference import stability as S
from raycheck.tracer.transforms import scale as Sc
from raycheck.tracer.transforms import translate as T

mp = X.mp
SQ = mp.sqrt


def close40(a, b):
    """|a - b| <= 1e-40 max(1, |b|), both taken in the oracle's 50-digit context."""
    a, b = mp.mpf(a), mp.mpf(b)
    return abs(a - b) <= mp.mpf(10) ** -40 * max(1, abs(b))




SPHERE = {"shape": "sphere"}
CUBE = {"shape": "cube"}
TORUS = {"shape": "torus", "params": {"major_radius": 1.0, "minor_radius": 0.25}}


# ---------------------------------------------------------------------------
# context hygiene
# ---------------------------------------------------------------------------


def test_private_context_leaves_global_mpmath_alone():
    assert X.mp.dps == 50
    assert mpmath.mp.dps == 15


# ---------------------------------------------------------------------------
# sphere: the seed's numeric example
# ---------------------------------------------------------------------------


def test_seed_sphere_roots_to_40_digits():
    # (3,2,3) + t (-3,-2,-3): A = 22, B = -22, C = 21 in A t^2 + 2 B t + C = 0,
    # so t = (22 -+ sqrt(22^2 - 22*21)) / 22 = 1 -+ sqrt(22)/22 = 1 -+ 1/sqrt(22).
    o, d = [[3.0, 2.0, 3.0]], [[-3.0, -2.0, -3.0]]
    r1 = X.exact_hits(SPHERE, o, d, exact=True)
    t1 = 1 - 1 / SQ(22)
    assert close40(r1["t_exact"][0], t1)
    assert r1["t"][0] == float(t1)
    assert round(r1["t"][0], 4) == 0.7868
    r2 = X.exact_hits(SPHERE, o, d, t_min=1.0, exact=True)
    t2 = 1 + 1 / SQ(22)
    assert close40(r2["t_exact"][0], t2)
    assert round(r2["t"][0], 4) == 1.2132
    # P1 = S (1 - t1) = (3, 2, 3)/sqrt(22); on the unit sphere N = P
    p1 = np.array([3.0, 2.0, 3.0]) / math.sqrt(22)
    np.testing.assert_allclose(r1["P"][0], p1, rtol=0, atol=1e-16)
    np.testing.assert_allclose(r1["N"][0], p1, rtol=0, atol=1e-16)
    np.testing.assert_allclose(r2["P"][0], -p1, rtol=0, atol=1e-16)
    # the line passes through the centre: margin 1 - p^2/r^2 = 1
    assert r1["margin"][0] == 1.0
    np.testing.assert_array_equal(r1["intervals"][0], [[float(t1), float(t2)]])


def test_sphere_silhouette_margin_and_tangent_touch():
    # the line y = b (z = 0) along x: distance b from the centre, margin 1 - b^2
    b = 0.75
    r = X.exact_hits(SPHERE, [[-5.0, b, 0.0]], [[1.0, 0.0, 0.0]], exact=True)
    assert r["margin"][0] == 1 - b * b
    assert close40(r["t_exact"][0], 5 - SQ(1 - mp.mpf(b) ** 2))
    # exactly tangent: a touch is no hit (regularised), margin exactly 0
    r = X.exact_hits(SPHERE, [[-5.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    assert not r["hit"][0] and r["margin"][0] == 0.0 and np.isinf(r["t"][0])
    assert np.all(np.isnan(r["P"][0])) and np.all(np.isnan(r["N"][0]))
    # one ulp inside the rim: a hit with chord 2 sqrt(1 - y^2)
    y = np.nextafter(1.0, 0.0)
    r = X.exact_hits(SPHERE, [[-5.0, y, 0.0]], [[1.0, 0.0, 0.0]], exact=True)
    assert r["hit"][0]
    assert close40(r["t_exact"][0], 5 - SQ(1 - mp.mpf(y) ** 2))
    assert r["margin"][0] == pytest.approx(2.0 ** -53 * 2, rel=1e-12)


def test_strict_t_min_skips_the_root_at_the_origin():
    # from (1, 0, 0) along -x: roots t = 0 and t = 2; t > t_min = 0 is strict
    r = X.exact_hits(SPHERE, [[1.0, 0.0, 0.0]], [[-1.0, 0.0, 0.0]])
    assert r["t"][0] == 2.0
    np.testing.assert_array_equal(r["N"][0], [-1.0, 0.0, 0.0])
    assert r["t_margin"][0] == 0.0


# ---------------------------------------------------------------------------
# the seed's ellipsoid, M = T(2, 4, 9) S(1, 4, 4)
# ---------------------------------------------------------------------------

ELLIPSOID_M = T([2.0, 4.0, 9.0]) @ Sc([1.0, 4.0, 4.0])


def test_exact_inverse_of_the_seed_ellipsoid():
    inv = X.exact_inverse(ELLIPSOID_M)
    F = Fraction
    assert inv == [[1, 0, 0, -2], [0, F(1, 4), 0, -1], [0, 0, F(1, 4), F(-9, 4)], [0, 0, 0, 1]]


def test_exact_inverse_is_exact_for_a_generic_matrix():
    m = np.array([[0.1, 0.7, -0.3, 1e8], [0.2, -0.5, 0.9, 3.0], [0.4, 0.3, 0.6, -2.5], [0, 0, 0, 1]])
    inv = X.exact_inverse(m)
    M = [[Fraction(float(x)) for x in row] for row in m]
    prod = [[sum(inv[i][k] * M[k][j] for k in range(4)) for j in range(4)] for i in range(4)]
    assert prod == [[int(i == j) for j in range(4)] for i in range(4)]


def test_ellipsoid_hits_along_its_axes():
    spec = {"shape": "sphere", "world_from_object": ELLIPSOID_M}
    # down the z axis from (2, 4, 20): object origin (0, 0, 11/4), direction (0, 0, -1/4);
    # z_obj = +-1 at t = (11/4 -+ 1) * 4 = 7 and 15, world z = 9 +- 4
    r = X.exact_hits(spec, [[2.0, 4.0, 20.0]], [[0.0, 0.0, -1.0]])
    assert r["t"][0] == 7.0
    np.testing.assert_array_equal(r["P"][0], [2.0, 4.0, 13.0])
    np.testing.assert_array_equal(r["N"][0], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(r["intervals"][0], [[7.0, 15.0]])
    # along -x from (10, 4, 9): x_obj = 8 - t, hits at t = 7 (x = 3) and 9 (x = 1)
    r = X.exact_hits(spec, [[10.0, 4.0, 9.0]], [[-1.0, 0.0, 0.0]])
    assert r["t"][0] == 7.0
    np.testing.assert_array_equal(r["intervals"][0], [[7.0, 9.0]])


def test_ellipsoid_normal_is_the_inverse_transpose():
    # object point q = (1, 1, 0)/sqrt 2 maps to P = (2 + 1/sqrt2, 4 + 4/sqrt2, 9); the normal is
    # M^-T q ~ (1, 1/4, 0), i.e. (4, 1, 0)/sqrt(17) -- not M q ~ (1, 4, 0).
    spec = {"shape": "sphere", "world_from_object": ELLIPSOID_M}
    s = 1 / math.sqrt(2)
    P = np.array([2 + s, 4 + 4 * s, 9.0])
    n = np.array([4.0, 1.0, 0.0]) / math.sqrt(17)
    o = P + 3 * n
    r = X.exact_hits(spec, [o], [-n])
    np.testing.assert_allclose(r["N"][0], n, rtol=0, atol=2e-15)
    np.testing.assert_allclose(r["P"][0], P, rtol=0, atol=1e-14)
    assert r["t"][0] == pytest.approx(3.0, rel=1e-14)


# ---------------------------------------------------------------------------
# cube
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_cube_faces(axis, side):
    o = np.zeros(3)
    d = np.zeros(3)
    o[axis] = 3.0 * side
    d[axis] = -side
    r = X.exact_hits(CUBE, [o], [d])
    n = np.zeros(3)
    n[axis] = side
    assert r["t"][0] == 2.0
    np.testing.assert_array_equal(r["N"][0], n)
    np.testing.assert_array_equal(r["P"][0], n)
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 4.0]])
    # the exit face after t_min = 2
    r = X.exact_hits(CUBE, [o], [d], t_min=2.0)
    assert r["t"][0] == 4.0
    np.testing.assert_array_equal(r["N"][0], -n)


def test_cube_exact_rational_t_and_margin():
    # from (-3, 0.1, 0.2) towards (1, 1/3-ish, ...): t = 2/dx exactly in rationals, rounded once
    o = [[-3.0, 0.1, 0.2]]
    d = [[3.0, 0.1, 0.05]]
    r = X.exact_hits(CUBE, o, d, exact=True)
    assert r["t_exact"][0] == Fraction(2) / Fraction(3.0)
    assert r["t"][0] == float(Fraction(2, 3))
    # chord (object units): exits x = 1 at t = 4/3 -> length (4/3 - 2/3) |d|
    assert r["margin"][0] == pytest.approx((2 / 3) * math.sqrt(9 + 0.01 + 0.0025), rel=1e-15)
    # the same ray through a scaled, translated cube M = T(1, 0, 0) S(2): x_world in [-1, 3]
    r = X.exact_hits({"shape": "cube", "world_from_object": T([1.0, 0.0, 0.0]) @ Sc(2.0)}, o, d, exact=True)
    assert r["t_exact"][0] == Fraction(2) / Fraction(3)
    np.testing.assert_array_equal(r["N"][0], [-1.0, 0.0, 0.0])


def test_cube_edge_tie_takes_the_first_axis_and_a_corner_touch_is_no_hit():
    r = X.exact_hits(CUBE, [[-3.0, -3.0, 0.0]], [[1.0, 1.0, 0.0]])
    assert r["t"][0] == 2.0
    np.testing.assert_array_equal(r["N"][0], [-1.0, 0.0, 0.0])
    # through the corner region only at one point: (-1, 1, 0) reached at t = 1, leaving at once
    r = X.exact_hits(CUBE, [[-2.0, 0.0, 0.0]], [[1.0, 1.0, 0.0]])
    assert not r["hit"][0] and r["margin"][0] == 0.0


# ---------------------------------------------------------------------------
# tapered cylinder and cone
# ---------------------------------------------------------------------------


def test_tapered_cylinder_base_and_cap():
    spec = {"shape": "tapered_cylinder", "params": {"s": 0.5}}
    r = X.exact_hits(spec, [[0.1, 0.2, -1.0]], [[0.0, 0.0, 1.0]])
    assert r["t"][0] == 1.0
    np.testing.assert_array_equal(r["N"][0], [0.0, 0.0, -1.0])
    np.testing.assert_array_equal(r["intervals"][0], [[1.0, 2.0]])
    r = X.exact_hits(spec, [[0.1, 0.2, -1.0]], [[0.0, 0.0, 1.0]], t_min=1.0)
    np.testing.assert_array_equal(r["N"][0], [0.0, 0.0, 1.0])
    # the cap has radius s = 0.5: at (0.6, 0, .) the axis-parallel ray misses the cap and
    # leaves through the side where 1 - z/2 = 0.6, z = 0.8
    r = X.exact_hits(spec, [[0.6, 0.0, -1.0]], [[0.0, 0.0, 1.0]])
    np.testing.assert_allclose(r["intervals"][0], [[1.0, 1.8]], rtol=1e-16)


def test_tapered_cylinder_side_normal():
    # horizontal through the axis at z = 0.5 (radius 0.75): x = -+0.75 at t = 1.25, 2.75;
    # gradient (2x, 2y, -2 (s-1)(1 + (s-1) z)) = (-1.5, 0, 0.75) -> (-2, 0, 1)/sqrt5
    spec = {"shape": "tapered_cylinder", "params": {"s": 0.5, "open": True}}
    r = X.exact_hits(spec, [[-2.0, 0.0, 0.5]], [[1.0, 0.0, 0.0]])
    assert r["t"][0] == 1.25
    np.testing.assert_allclose(r["N"][0], np.array([-2.0, 0.0, 1.0]) / math.sqrt(5), rtol=0, atol=1e-16)
    np.testing.assert_array_equal(r["crossings"][0], [1.25, 2.75])
    assert r["intervals"][0].shape == (0, 2)  # open: no solid
    # axis-parallel rays never cross an open cylinder's side (A = B = 0)
    r = X.exact_hits({"shape": "tapered_cylinder", "params": {"s": 1.0, "open": True}},
                     [[0.3, 0.2, -1.0], [1.5, 0.0, -1.0]], [[0.0, 0.0, 1.0]] * 2)
    assert not r["hit"].any()
    np.testing.assert_allclose(r["margin"], [1 - 0.13, 1 - 2.25], rtol=1e-15)


def test_cone_apex_and_generator_parallel_rays():
    cone = {"shape": "tapered_cylinder", "params": {"s": 0.0}}
    # down the axis: enters at the apex (normal: the axis) at t = 2, leaves through the base at t = 3
    r = X.exact_hits(cone, [[0.0, 0.0, 3.0]], [[0.0, 0.0, -1.0]])
    assert r["t"][0] == 2.0
    np.testing.assert_array_equal(r["N"][0], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 3.0]])
    # parallel to a generator: d = (-3, -4, 5)/8 (exact binary), A = 9 + 16 - 25 = 0, one linear
    # side root. From (0.25, 0, -1): the base z = 0 at t = 1.6, at (-0.35, -0.8), inside the disc.
    # Side: (0.25 - 3t/8)^2 + (t/2)^2 = (2 - 5t/8)^2 -> 1/16 - 3t/16 = 4 - 5t/2 -> t = 63/37.
    r = X.exact_hits(cone, [[0.25, 0.0, -1.0]], [[-0.375, -0.5, 0.625]], exact=True)
    assert close40(r["t_exact"][0], mp.mpf(8) / 5)
    r = X.exact_hits(cone, [[0.25, 0.0, -1.0]], [[-0.375, -0.5, 0.625]], t_min=1.6, exact=True)
    assert close40(r["t_exact"][0], mp.mpf(63) / 37)
    # a line lying on the cone (a generator through the apex) does not enter it
    r = X.exact_hits(cone, [[3.0, 4.0, -4.0]], [[-3.0, -4.0, 5.0]])
    assert not r["hit"][0] and r["margin"][0] == 0.0


# ---------------------------------------------------------------------------
# torus
# ---------------------------------------------------------------------------


def test_torus_roots_along_the_axis_plane():
    # along x through the centre: x = -+(R +- r) at t = 5 -+ 1.25, 5 -+ 0.75
    r = X.exact_hits(TORUS, [[-5.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], exact=True)
    np.testing.assert_array_equal(r["intervals"][0], [[3.75, 4.25], [5.75, 6.25]])
    assert close40(r["t_exact"][0], mp.mpf("3.75"))
    np.testing.assert_array_equal(r["N"][0], [-1.0, 0.0, 0.0])
    assert r["margin"][0] == 0.5  # chord of the first interval: 2 r
    r = X.exact_hits(TORUS, [[-5.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], t_min=3.75)
    assert r["t"][0] == 4.25
    np.testing.assert_allclose(r["N"][0], [1.0, 0.0, 0.0], atol=1e-30)  # the inner wall faces the hole
    # diagonal in the xz plane: rho = sqrt2 |t - 5|, crossings at t = 5 +- (R +- r)/sqrt2
    r = X.exact_hits(TORUS, [[-5.0, 0.0, -5.0]], [[1.0, 0.0, 1.0]], exact=True)
    assert close40(r["t_exact"][0], 5 - mp.mpf("1.25") / SQ(2))
    np.testing.assert_allclose(r["crossings"][0], 5 + np.array([-1.25, -0.75, 0.75, 1.25]) / math.sqrt(2),
                               rtol=4e-16)
    # vertically through the tube centre x = R: y = +-r at t = 4.75, 5.25
    r = X.exact_hits(TORUS, [[1.0, 5.0, 0.0]], [[0.0, -1.0, 0.0]])
    np.testing.assert_array_equal(r["intervals"][0], [[4.75, 5.25]])
    np.testing.assert_array_equal(r["N"][0], [0.0, 1.0, 0.0])
    # through the hole along y: no hit; the gap to the tube is R - r
    r = X.exact_hits(TORUS, [[0.0, 5.0, 0.0]], [[0.0, -1.0, 0.0]])
    assert not r["hit"][0] and r["margin"][0] == pytest.approx(-0.75, rel=1e-15)


def test_torus_near_double_root():
    # along x at height y = r - delta: the first chord is 2 sqrt(r^2 - y^2); at y = r + delta, a miss
    # with gap delta. delta = 2^-40 (~9e-13 r): far below float64 resolution of the quartic.
    delta = 2.0 ** -40
    y = 0.25 - delta
    r = X.exact_hits(TORUS, [[-5.0, y, 0.0]], [[1.0, 0.0, 0.0]], exact=True)
    chord = 2 * SQ(mp.mpf(0.25) ** 2 - mp.mpf(y) ** 2)
    assert r["hit"][0]
    assert r["margin"][0] == pytest.approx(float(chord), rel=1e-12)
    assert close40(r["t_exact"][0], 4 - SQ(mp.mpf(0.25) ** 2 - mp.mpf(y) ** 2))
    r = X.exact_hits(TORUS, [[-5.0, 0.25 + delta, 0.0]], [[1.0, 0.0, 0.0]])
    assert not r["hit"][0]
    assert r["margin"][0] == pytest.approx(-delta, rel=1e-6)


def test_torus_far_away_and_transformed():
    # from 1e4 along x: t = 1e4 - 1.25 exactly
    r = X.exact_hits(TORUS, [[-1e4, 0.0, 0.0]], [[1.0, 0.0, 0.0]], exact=True)
    assert close40(r["t_exact"][0], mp.mpf(10000) - mp.mpf("1.25"))
    assert r["t"][0] == 9998.75
    # scaled by 1e4 (world), the same object-space ray: same t, margin in object units
    spec = dict(TORUS, world_from_object=Sc(1e4))
    r = X.exact_hits(spec, [[-5e4, 0.0, 0.0]], [[1e4, 0.0, 0.0]])
    assert r["t"][0] == 3.75 and r["margin"][0] == 0.5


# ---------------------------------------------------------------------------
# plane, mesh, CSG, scenes
# ---------------------------------------------------------------------------


def test_plane():
    r = X.exact_hits({"shape": "plane"}, [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]],
                     [[0.0, -1.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    assert list(r["t"][:2]) == [1.0, 1.0] and not r["hit"][2]
    np.testing.assert_array_equal(r["N"][0], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(r["intervals"][0], [[1.0, np.inf]])
    np.testing.assert_array_equal(r["intervals"][1], [[-np.inf, 1.0]])
    assert r["margin"][0] == pytest.approx(1 / math.sqrt(2), rel=1e-15) and r["margin"][2] == 0.0


def _cube_mesh():
    V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])

    def i(x, y, z):
        return (x > 0) * 4 + (y > 0) * 2 + (z > 0)

    F = []
    for a, b, c, d in [(i(1, -1, -1), i(1, 1, -1), i(1, 1, 1), i(1, -1, 1)),
                       (i(-1, -1, -1), i(-1, -1, 1), i(-1, 1, 1), i(-1, 1, -1)),
                       (i(-1, 1, -1), i(-1, 1, 1), i(1, 1, 1), i(1, 1, -1)),
                       (i(-1, -1, -1), i(1, -1, -1), i(1, -1, 1), i(-1, -1, 1)),
                       (i(-1, -1, 1), i(1, -1, 1), i(1, 1, 1), i(-1, 1, 1)),
                       (i(-1, -1, -1), i(-1, 1, -1), i(1, 1, -1), i(1, -1, -1))]:
        F += [[a, b, c], [a, c, d]]
    return {"shape": "mesh", "params": {"vertices": V, "faces": np.array(F)}}


def test_closed_mesh_equals_the_cube_primitive():
    mesh = _cube_mesh()
    rng = np.random.default_rng(5)
    o = 4 * rng.normal(size=(60, 3))
    d = rng.uniform(-0.9, 0.9, (60, 3)) - o
    rm, rc = X.exact_hits(mesh, o, d), X.exact_hits(CUBE, o, d)
    np.testing.assert_array_equal(rm["hit"], rc["hit"])
    np.testing.assert_array_equal(rm["t"], rc["t"])
    for a, b in zip(rm["intervals"], rc["intervals"], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(rm["N"][rm["hit"]], rc["N"][rc["hit"]])
    # through the edge x = y = -1 (both faces' triangles touch it) and out through x = y = 1
    r = X.exact_hits(mesh, [[-3.0, -3.0, 0.0]], [[1.0, 1.0, 0.0]])
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 4.0]])
    # through a face diagonal (the shared edge of a face's two triangles)
    r = X.exact_hits(mesh, [[-3.0, 0.3, 0.3]], [[1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 4.0]])
    assert r["margin"][0] == 0.0


def test_triangles_degenerate_and_in_plane():
    # triangle 0 is real; 1 is collinear (y = -1 from x = -1 to 3); 2 repeats a vertex
    tri = {"shape": "mesh", "params": {"vertices": np.array([[-1.0, -1, 0], [1, -1, 0], [0, 1, 0], [3, -1, 0]]),
                                       "faces": np.array([[0, 1, 2], [0, 3, 1], [1, 1, 2]])}}
    # straight down through (0, -0.5): hits triangle 0 at t = 1, normal +z by the winding
    r = X.exact_hits(tri, [[0.0, -0.5, 1.0]], [[0.0, 0.0, -1.0]])
    assert r["t"][0] == 1.0
    np.testing.assert_array_equal(r["N"][0], [0.0, 0.0, 1.0])
    assert r["intervals"][0].shape == (0, 2)  # open mesh: crossings only
    # zero-area triangles are never hit; vertex 1 of the real triangle is (closed triangles)
    r = X.exact_hits(tri, [[1.5, -1.0, 1.0], [1.0, -1.0, 1.0]], [[0.0, 0.0, -1.0]] * 2)
    assert not r["hit"][0] and r["hit"][1]
    r = X.exact_hits(tri, [[1.5, -0.75, 1.0]], [[0.0, 0.0, -1.0]])
    assert not r["hit"][0]
    # in the triangle's plane: parallel, no crossing
    r = X.exact_hits(tri, [[-3.0, -0.5, 0.0]], [[1.0, 0.0, 0.0]])
    assert not r["hit"][0]


def test_csg_regularised_sets_and_flipped_normals():
    small = {"shape": "sphere", "world_from_object": Sc(0.5)}
    diff = {"shape": "difference", "children": [CUBE, small]}
    r = X.exact_csg(diff, [[-3.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], t_min=2.0)
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 2.5], [3.5, 4.0]])
    assert r["t"][0] == 2.5 and r["leaf"][0] == 1
    np.testing.assert_array_equal(r["N"][0], [1.0, 0.0, 0.0])  # the sphere's (-1,0,0), flipped
    # A - A is empty, A u A = A, A n A = A, even with exactly coincident faces
    o, d = [[-3.0, 0.2, 0.1]], [[1.0, 0.0, 0.0]]
    a = X.exact_hits(CUBE, o, d)["intervals"][0]
    for op, want in (("difference", np.zeros((0, 2))), ("union", a), ("intersection", a)):
        got = X.exact_csg({"shape": op, "children": [CUBE, CUBE]}, o, d)["intervals"][0]
        np.testing.assert_array_equal(got, want)
    # touching pieces merge: [-1, 1] u [1, 3] along x is [-1, 3]
    u = {"shape": "union", "children": [CUBE, {"shape": "cube", "world_from_object": T([2.0, 0.0, 0.0])}]}
    r = X.exact_csg(u, [[-3.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]])
    np.testing.assert_array_equal(r["intervals"][0], [[2.0, 6.0]])
    # an open cylinder is no CSG operand
    with pytest.raises(ValueError, match="closed solid"):
        X.exact_csg({"shape": "union", "children": [{"shape": "tapered_cylinder", "params": {"open": True}}]},
                    o, d)


def test_node_and_spec_agree_and_scene_picks_the_nearest():
    from raycheck.tracer.scene import DEFAULT_MATERIAL, Node

    m = T([0.0, 0.0, -5.0])
    node = Node("sphere", "s", m, m, DEFAULT_MATERIAL, {}, [], "", 0)
    o, d = [[0.0, 0.0, 0.0]], [[0.0, 0.0, -1.0]]
    a = X.exact_hits(node, o, d)
    b = X.exact_hits({"shape": "sphere", "world_from_object": m}, o, d)
    assert a["t"][0] == b["t"][0] == 4.0
    r = X.exact_scene_hits([{"shape": "sphere", "world_from_object": T([0, 0, -9.0])}, node], o, d)
    assert r["t"][0] == 4.0 and r["id"][0] == 1


def test_bad_input_raises():
    with pytest.raises(ValueError, match="singular"):
        X.exact_hits({"shape": "sphere", "world_from_object": Sc([1.0, 0.0, 1.0])}, [[0, 0, 5.0]], [[0, 0, -1.0]])
    with pytest.raises(ValueError, match="zero ray direction"):
        X.exact_hits(SPHERE, [[0, 0, 5.0]], [[0, 0, 0.0]])
    with pytest.raises(ValueError, match="affine"):
        m = np.eye(4)
        m[3, 0] = 1.0
        X.exact_hits({"shape": "sphere", "world_from_object": m}, [[0, 0, 5.0]], [[0, 0, -1.0]])


# ---------------------------------------------------------------------------
# shadow feelers
# ---------------------------------------------------------------------------


def test_exact_shadow():
    occ = [{"shape": "sphere", "world_from_object": T([0.0, 5.0, 0.0])}]
    light = [0.0, 10.0, 0.0]
    pts = [[0.0, 0.0, 0.0],  # blocked by the sphere on the way
           [5.0, 0.0, 0.0],  # clear
           [0.0, 10.0, 0.0],  # at the light: a zero-length feeler is never blocked
           [1.0, 0.0, 0.0]]  # the feeler (1,0,0)->(0,10,0) passes x = 0.5 at y = 5: inside
    np.testing.assert_array_equal(X.exact_shadow(pts, light, occ), [True, False, False, True])
    # tangent: the feeler from (1, 0, 0) straight up touches the sphere at (1, 5, 0) -- no shadow
    assert not X.exact_shadow([[1.0, 0.0, 0.0]], [1.0, 10.0, 0.0], occ)[0]
    # an occluder beyond the light does not block; one touching the light's side does
    assert not X.exact_shadow([[0.0, 0.0, 0.0]], [0.0, 3.0, 0.0], occ)[0]
    near = [{"shape": "sphere", "world_from_object": T([0.0, 10.0 - 1e-6 - 1e-3, 0.0]) @ Sc(1e-3)}]
    assert X.exact_shadow([[0.0, 0.0, 0.0]], light, near)[0]


# ---------------------------------------------------------------------------
# refraction
# ---------------------------------------------------------------------------


def test_snell_at_30_degrees():
    # air -> glass, eta = 1/1.5: sin(theta_t) = sin(30)/1.5 = 1/3, cos(theta_t) = sqrt(8/9)
    d = [[0.5, -math.sqrt(3) / 2, 0.0]]
    for n in ([[0.0, 1.0, 0.0]], [[0.0, -2.0, 0.0]]):  # either side, any length
        out, tir, k = X.exact_refraction(d, n, 1 / 1.5)
        assert not tir[0]
        np.testing.assert_allclose(out[0], [1 / 3, -math.sqrt(8 / 9), 0.0], rtol=0, atol=2e-16)
        assert k[0] == pytest.approx(8 / 9, rel=1e-15)


def test_critical_angle_and_total_internal_reflection():
    # glass -> air, eta = 1.5: cos(theta_c) = sqrt(1 - 1/eta^2) = sqrt(5)/3
    eta = 1.5
    cc = math.sqrt(5) / 3
    above, below = cc * (1 + 1e-12), cc * (1 - 1e-12)
    d = [[math.sqrt(1 - c * c), -c, 0.0] for c in (above, below, 1.0, 0.0)]
    out, tir, k = X.exact_refraction(d, [[0.0, 1.0, 0.0]] * 4, eta)
    np.testing.assert_array_equal(tir, [False, True, False, True])
    for i, _c in enumerate((above, below, 1.0, 0.0)):
        s2 = mp.mpf(d[i][0]) ** 2 + mp.mpf(d[i][1]) ** 2
        want = 1 + mp.mpf(eta) ** 2 * (mp.mpf(d[i][1]) ** 2 / s2 - 1)
        assert k[i] == float(want)
    assert k[0] == pytest.approx(2 * 1e-12 * 5 / 4, rel=1e-3)  # k ~ 2 eta^2 c^2 (relative offset)
    np.testing.assert_allclose(out[1], [d[1][0], below, 0.0], rtol=1e-15)  # the mirror direction
    np.testing.assert_array_equal(out[2], [0.0, -1.0, 0.0])  # normal incidence goes straight on
    assert np.all(np.abs(np.linalg.norm(out, axis=1) - 1) <= 2.3e-16)


# ---------------------------------------------------------------------------
# the exact slab predicate (S05)
# ---------------------------------------------------------------------------


def test_slab_predicate_36_combinations():
    from raycheck.reference.stability.intersection import _s05_rays

    o, d, labels = _s05_rays(np.random.default_rng(0), 0)
    assert len(o) == 36
    r = X.exact_slab(o, d, [-1, -1, -1], [1, 1, 1])
    want = np.array(["outside" not in lab for lab in labels])
    np.testing.assert_array_equal(r["hit"], want)
    np.testing.assert_array_equal(r["t_near"][want], 2.0)
    np.testing.assert_array_equal(r["t_far"][want], 4.0)
    assert not np.isnan(r["t_near"]).any() and not np.isnan(r["t_far"]).any()
    # the cube primitive agrees on all 36 (a ray lying in a face is inside the closed cube)
    np.testing.assert_array_equal(X.exact_hits(CUBE, o, d)["hit"], want)
    # -0 and +0 directions give the same answers (labels: axis, side, sign of zero, origin)
    h = r["hit"].reshape(6, 2, 3)
    np.testing.assert_array_equal(h[:, 0], h[:, 1])
    assert sum("d=-0" in lab for lab in labels) == 18


def test_slab_touching_and_flat_boxes():
    # a flat box (z from 0 to 0): crossing rays hit with t_near == t_far
    r = X.exact_slab([[0.0, 0.0, 1.0]], [[0.1, 0.1, -1.0]], [-1, -1, 0], [1, 1, 0])
    assert r["hit"][0] and r["t_near"][0] == r["t_far"][0] == 1.0
    # touching a corner counts for a closed box
    r = X.exact_slab([[-2.0, 0.0, 0.0]], [[1.0, 1.0, 0.0]], [-1, -1, -1], [1, 1, 1])
    assert r["hit"][0] and r["t_near"][0] == r["t_far"][0] == 1.0
    # behind the origin: the line meets the box, the ray does not
    r = X.exact_slab([[3.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [-1, -1, -1], [1, 1, 1])
    assert r["hit_line"][0] and not r["hit"][0]


def test_oracle_speed_floor():
    # generous floor (the README target is >= 2000 sphere rays/s on this machine)
    rates = X.benchmark(n=200)
    assert rates["sphere"] > 300 and rates["torus"] > 50


# ---------------------------------------------------------------------------
# the stability harness against small float reference implementations
# ---------------------------------------------------------------------------


class LocalAPI(S.TracerAPI):
    """A float32/float64 reference for spheres and the unit cube (tests only).

    Camera-relative like our tracer. ``quadratic``: 'naive' (b^2 - ac) or
    'haines' (the RTG ch. 7 discriminant); ``slab``: 'naive' (np.minimum and
    np.maximum of 0 * inf) or 'robust'; ``offset``: spawn offsets on or off.
    """

    def __init__(self, *, quadratic="haines", slab="robust", offset=True):
        self.quadratic, self.slab_kind, self.offset = quadratic, slab, offset

    def _local(self, scene, precision):
        dt = np.dtype(precision)
        node = scene.objects[0]
        eye = np.asarray(scene.camera.eye, float)
        inv = np.linalg.inv(T(-eye) @ node.world_from_object)
        return dt, node.shape, inv.astype(dt), eye

    def _sphere(self, o, d, t_min, dt):
        a = np.sum(d * d, 1)
        b = np.sum(o * d, 1)
        c = np.sum(o * o, 1) - dt.type(1)
        if self.quadratic == "naive":
            disc = b * b - a * c
        else:
            f = o - (b / a)[:, None] * d
            disc = a * (dt.type(1) - np.sum(f * f, 1))
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(np.maximum(disc, 0))
            q = -(b + np.where(b >= 0, sq, -sq))
            r0, r1 = q / a, c / q
        lo, hi = np.minimum(r0, r1), np.maximum(r0, r1)
        t = np.where(lo > t_min, lo, np.where(hi > t_min, hi, np.inf))
        return np.where(disc >= 0, t, np.inf)

    def _box(self, o, d, lo, hi, dt):
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = dt.type(1) / d
            ta, tb = (lo - o) * inv, (hi - o) * inv
        if self.slab_kind == "naive":
            return np.max(np.minimum(ta, tb), 1), np.min(np.maximum(ta, tb), 1)
        t_lo, t_hi = np.fmin(ta, tb), np.fmax(ta, tb)
        zero = d == 0
        inside = (o >= lo) & (o <= hi)
        t_lo = np.where(zero, np.where(inside, -np.inf, np.inf), t_lo)
        t_hi = np.where(zero, np.where(inside, np.inf, -np.inf), t_hi)
        near, far = np.max(t_lo, 1), np.min(t_hi, 1)
        with np.errstate(invalid="ignore"):
            return near, np.where(np.isfinite(far), far + np.abs(far) * 4 * np.finfo(dt).eps, far)

    def _trace_local(self, shape, inv, o, d, t_min, dt):
        oo = o @ inv[:3, :3].T + inv[:3, 3]
        dd = d @ inv[:3, :3].T
        if shape == "sphere":
            t = self._sphere(oo, dd, t_min, dt)
            nobj = oo + np.where(np.isfinite(t), t, 0)[:, None] * dd
        else:
            near, far = self._box(oo, dd, -np.ones(3, dt), np.ones(3, dt), dt)
            ok = near <= far
            t = np.where(ok & (near > t_min), near, np.where(ok & (far > t_min), far, np.inf))
            p = oo + np.where(np.isfinite(t), t, 0)[:, None] * dd
            nobj = np.where(np.abs(p) == np.max(np.abs(p), 1, keepdims=True), np.sign(p), 0)
        n = nobj @ inv[:3, :3]
        with np.errstate(invalid="ignore"):
            n = n / np.linalg.norm(n, axis=1, keepdims=True)
        return t.astype(float), n.astype(float)

    def intersect(self, scene, origins, directions, *, t_min=0.0, precision="float64", extents=None):
        dt, shape, inv, eye = self._local(scene, precision)
        o = (np.asarray(origins, float) - eye).astype(dt)
        d = np.asarray(directions, float).astype(dt)
        t, n = self._trace_local(shape, inv, o, d, t_min, dt)
        hit = np.isfinite(t)
        P = np.where(hit[:, None], eye + o + np.where(hit, t, 0)[:, None] * d, 0.0)
        return {"t": t, "hit": hit, "id": np.where(hit, 0, -1), "P": P, "N": np.where(hit[:, None], n, 0.0)}

    def slab(self, origins, directions, lo, hi, *, precision="float64"):
        dt = np.dtype(precision)
        near, far = self._box(np.asarray(origins).astype(dt), np.asarray(directions).astype(dt),
                              np.asarray(lo, dt), np.asarray(hi, dt), dt)
        return near.astype(float), far.astype(float)

    def bbox(self, *a, **k):
        raise S.NotAvailable("no separate box test in the local reference")

    def spawn_and_trace(self, scene, points, normals, t_hit, d_hit, d_new, *, precision="float64"):
        dt, shape, inv, eye = self._local(scene, precision)
        p = (np.asarray(points, float) - eye).astype(dt)
        n = np.asarray(normals, float).astype(dt)
        dn = np.asarray(d_new, float).astype(dt)
        o = p
        if self.offset:
            mag = np.max(np.abs(p), 1) + np.abs(np.asarray(t_hit, float)) * np.max(np.abs(d_hit), 1)
            delta = (128 * np.finfo(dt).eps * mag).astype(dt)
            side = np.where(np.sum(n * dn, 1) >= 0, 1, -1).astype(dt)
            o = p + (side * delta)[:, None] * n
        t, _ = self._trace_local(shape, inv, o, dn, 0.0, dt)
        return {"t": t, "hit": np.isfinite(t), "origin_local": o, "shift": eye}


class RefractAPI(S.TracerAPI):
    """Refraction only: guarded (branch on k < 0, renormalise) or the bare sqrt(k)."""

    def __init__(self, guarded):
        self.guarded = guarded

    def refract(self, d, n, eta, *, precision="float64"):
        dt = np.dtype(precision)
        d = np.asarray(d, dt)
        n = np.asarray(n, dt)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        c = -np.sum(d * n, 1)
        n = np.where((c < 0)[:, None], -n, n)
        c = np.abs(c)
        e = dt.type(eta)
        k = 1 + e * e * (c * c - 1)
        tir = k < 0
        with np.errstate(invalid="ignore"):
            root = np.sqrt(np.maximum(k, 0)) if self.guarded else np.sqrt(k)
        t = e * d + (e * c - root)[:, None] * n
        if self.guarded:
            t = np.where(tir[:, None], d + (2 * c)[:, None] * n, t)
            t = t / np.linalg.norm(t, axis=1, keepdims=True)
        return t.astype(float), tir


def test_s17_fails_an_unguarded_sqrt():
    good = S.run_case("S17", precision="float64", fast=True, api=RefractAPI(True))
    bad = S.run_case("S17", precision="float64", fast=True, api=RefractAPI(False))
    assert good.passed, good.line()
    assert not bad.passed and bad.nonfinite > 0


def test_s01_fails_the_naive_quadratic_and_passes_the_stable_one():
    for precision in ("float32", "float64"):
        good = S.run_case("S01", precision=precision, fast=True, api=LocalAPI(quadratic="haines"))
        bad = S.run_case("S01", precision=precision, fast=True, api=LocalAPI(quadratic="naive"))
        assert good.passed, good.line()
        assert not bad.passed and bad.wrong_outside_band > 0, bad.line()
    # naive float32 at D/r = 1e4 misclassifies even central rays (margin ~ 1)
    bad32 = S.run_case("S01", precision="float32", fast=True, api=LocalAPI(quadratic="naive"))
    c4 = next(c for c in bad32.configs if c["label"] == "D=1e+04")
    assert c4["wrong"] > 0 and c4["worst_wrong_margin"] > 0.1


def test_s02_fails_without_spawn_offsets():
    good = S.run_case("S02", precision="float64", fast=True, api=LocalAPI(offset=True))
    bad = S.run_case("S02", precision="float64", fast=True, api=LocalAPI(offset=False))
    assert good.passed, good.line()
    assert not bad.passed
    spurious = sum(c["spurious_self_hits"] for c in bad.configs)
    assert spurious > 0.05 * bad.n_rays  # the catalogue measured 25-34 %


def test_s05_fails_the_naive_slab():
    good = S.run_case("S05", precision="float64", fast=True, api=LocalAPI(slab="robust"))
    bad = S.run_case("S05", precision="float64", fast=True, api=LocalAPI(slab="naive"))
    assert good.passed, good.line()
    assert not bad.passed
    c = bad.configs[0]
    assert c["wrong_slab_36"] > 0 and c["nan_slab"] > 0


def test_results_are_json_safe_and_skips_are_explicit():
    r = S.run_case("S05", precision="float32", fast=True, api=LocalAPI())
    json.dumps(r.to_dict(), allow_nan=False)
    assert "S05" in r.line()
    s = S.run_case("S10", precision="float32", fast=True, api=LocalAPI())
    assert s.passed is None and "float32" in s.skipped
    with pytest.raises(ValueError):
        S.run_case("S01", precision="float16")


def test_every_case_generates_with_a_few_rays():
    assert sorted(S.CASES) == [f"S{i:02d}" for i in range(1, 21) if i != 16]
    for cid, case in S.CASES.items():
        for precision in case.precisions:
            ci = case.generate(np.random.default_rng(case.seed), n=12, precision=precision)
            assert ci.case_id == cid and ci.configs, cid
            for c in ci.configs:
                if c.margin is not None:
                    assert np.all(np.isfinite(c.margin)), (cid, c.label)
