"""The exact oracle's triangle meshes: exact rational ray/triangle crossings, parity and winding inside tests.

Split out of :mod:`raycheck.reference.exact_prims` (the other primitives);
:mod:`raycheck.reference.exact` states the conventions and combines them.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np

from raycheck.reference.exact_prims import _MPF, _Line, _Prim, _true_runs, mp


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class _Mesh(_Prim):
    """Triangles, tested exactly in world space (affine maps keep incidence and t).

    Edge signs are Pluecker side products computed once per undirected edge,
    so the two triangles sharing an edge see exact negatives (watertight).
    """

    kind = "mesh"

    def __init__(self, shape, m, params, leaf):
        super().__init__(shape, m, params, leaf)
        V = np.asarray(params["vertices"], dtype=float).reshape(-1, 3)
        F = np.asarray(params["faces"], dtype=np.int64).reshape(-1, 3)
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise ValueError("mesh face index out of range")
        A, T = self.x.Af, self.x.Tf
        W = []
        for v in V:
            vf = [Fraction(float(c)) for c in v]
            W.append(tuple(A[i][0] * vf[0] + A[i][1] * vf[1] + A[i][2] * vf[2] + T[i] for i in range(3)))
        self.W = W
        self.F = F
        self.edges = {}  # (i, j) with i < j -> (v_j - v_i, v_i x v_j)
        use = {}  # (i, j) with i < j -> [uses i->j, uses j->i]
        for f in F:
            for u, v in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
                u, v = int(u), int(v)
                key = (u, v) if u < v else (v, u)
                use.setdefault(key, [0, 0])[0 if u < v else 1] += 1
                if key not in self.edges:
                    a, b = W[key[0]], W[key[1]]
                    self.edges[key] = ((b[0] - a[0], b[1] - a[1], b[2] - a[2]), _cross(a, b))
        # closed and consistently oriented: every edge used once each way
        self.closed = len(F) > 0 and all(c == [1, 1] for c in use.values())
        self.solid = self.closed
        self.n = []
        self.an = []
        for f in F:
            a, b, c = W[f[0]], W[f[1]], W[f[2]]
            n = _cross((b[0] - a[0], b[1] - a[1], b[2] - a[2]), (c[0] - a[0], c[1] - a[1], c[2] - a[2]))
            self.n.append(n)
            self.an.append(_dot(a, n))
        Wf = np.array([[float(c) for c in w] for w in W]).reshape(-1, 3)
        self.Wf = Wf
        if len(F):
            tri = Wf[F]
            self.cen = tri.mean(axis=1)
            self.rad = np.max(np.linalg.norm(tri - self.cen[:, None, :], axis=2), axis=1)
        else:
            self.cen = np.zeros((0, 3))
            self.rad = np.zeros(0)
        self._Wmp = None

    def _candidates(self, o, d):
        of = np.array([float(x) for x in o])
        df = np.array([float(x) for x in d])
        dn = np.linalg.norm(df)
        if dn == 0:
            raise ValueError("zero ray direction")
        rel = self.cen - of
        dist = np.linalg.norm(np.cross(rel, df), axis=1) / dn
        slack = 1e-9 * (np.linalg.norm(rel, axis=1) + self.rad) + 1e-300
        return np.nonzero(dist <= self.rad * (1 + 1e-9) + slack)[0]

    def line(self, o, d, t_min):
        L = _Line(self)
        cand = self._candidates(o, d)
        O = tuple(Fraction(x) for x in o)
        D = tuple(Fraction(x) for x in d)
        mom = _cross(O, D)
        side_cache = {}

        def side(u, v):
            key = (u, v) if u < v else (v, u)
            s = side_cache.get(key)
            if s is None:
                U, Vm = self.edges[key]
                s = _dot(D, Vm) + _dot(U, mom)
                side_cache[key] = s
            return s if u < v else -s

        hits = []
        best_miss = None
        on_edge = False
        for j in cand:
            a, b, c = (int(x) for x in self.F[j])
            s_ab, s_bc, s_ca = side(a, b), side(b, c), side(c, a)
            det = s_ab + s_bc + s_ca  # = d . ((b - a) x (c - a))
            if det == 0:
                continue  # parallel to the plane, or a degenerate triangle
            lam = min(s_bc / det, s_ca / det, s_ab / det)
            if lam < 0:
                if best_miss is None or lam > best_miss:
                    best_miss = lam
                continue
            if lam == 0:
                on_edge = True
            t = (self.an[j] - _dot(O, self.n[j])) / det
            hits.append((t, j, lam))
        hits.sort(key=lambda h: h[0])
        dedup = []
        for h in hits:
            if dedup and dedup[-1][0] == h[0]:
                continue
            dedup.append(h)
        if hits:
            L.margin = float(min(h[2] for h in hits))
        else:
            L.margin = float(best_miss) if best_miss is not None else -1.0
        cross = [(t, (L, j, False)) for t, j, _ in dedup]
        if not self.closed:
            L.pieces = None
            L.cross = cross
            return L
        if not on_edge and len(dedup) == len(hits) and len(cross) % 2 == 0:
            L.pieces = [(cross[i][0], cross[i + 1][0], cross[i][1], cross[i + 1][1])
                        for i in range(0, len(cross), 2)]
            return L
        # A crossing on an edge or vertex (or coinciding crossings): decide
        # inside/outside between crossings by an exact parity count from the
        # midpoint (falling back to the winding number).
        inside = []
        for i in range(len(cross) - 1):
            tm = (Fraction(cross[i][0]) + Fraction(cross[i + 1][0])) / 2
            inside.append(self._inside(tuple(O[k] + tm * D[k] for k in range(3))))
        L.pieces = [(cross[i][0], cross[e][0], cross[i][1], cross[e][1]) for i, e in _true_runs(inside)]
        return L

    _PROBES = ((0.5773502691896258, 0.4082482904638631, 0.7071067811865476),
               (-0.26726124191242440, 0.8017837257372732, 0.5345224838248488),
               (0.8164965809277261, -0.4082482904638631, -0.4082482904638631),
               (-0.6324555320336759, -0.3162277660168379, 0.7071067811865476),
               (0.1543033499620919, -0.9258200997725514, 0.3450327796711771))

    def _inside(self, P):
        """Exact point-in-closed-mesh test by the parity of a probe ray (P: Fractions, off the surface)."""
        for r in self._PROBES:
            R = tuple(Fraction(x) for x in r)
            mom = _cross(P, R)
            count = 0
            clean = True
            for j in self._candidates(P, r):
                a, b, c = (int(x) for x in self.F[j])
                s = []
                for u, v in ((a, b), (b, c), (c, a)):
                    key = (u, v) if u < v else (v, u)
                    U, Vm = self.edges[key]
                    x = _dot(R, Vm) + _dot(U, mom)
                    s.append(x if u < v else -x)
                det = s[0] + s[1] + s[2]
                if det == 0:
                    if not any(s):
                        continue  # a degenerate triangle
                    clean = False  # the probe runs in a triangle's plane: try another
                    break
                lam = min(x / det for x in s)
                if lam < 0:
                    continue
                if lam == 0:
                    clean = False  # the probe grazes an edge: try another
                    break
                if (self.an[j] - _dot(P, self.n[j])) / det > 0:
                    count += 1
            if clean:
                return count % 2 == 1
        return abs(self._winding([_MPF(x) for x in P])) > 0.5

    def _winding(self, p):
        if self._Wmp is None:
            self._Wmp = [[_MPF(c) for c in w] for w in self.W]
        W = self._Wmp
        total = _MPF(0)
        for f in self.F:
            a = [W[f[0]][k] - p[k] for k in range(3)]
            b = [W[f[1]][k] - p[k] for k in range(3)]
            c = [W[f[2]][k] - p[k] for k in range(3)]
            la, lb, lc = mp.sqrt(_dot(a, a)), mp.sqrt(_dot(b, b)), mp.sqrt(_dot(c, c))
            num = _dot(a, _cross(b, c))
            den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
            total += 2 * mp.atan2(num, den)
        return total / (4 * mp.pi)

    def normal_world(self, line, tag, t):
        n = self.n[tag]
        w = [_MPF(x) * self.x.det_sign for x in n]
        s = mp.sqrt(_dot(w, w))
        if not s:
            return [mp.nan, mp.nan, mp.nan]
        return [x / s for x in w]
