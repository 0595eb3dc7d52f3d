"""Whitted shading with POV-Ray 3.7's classic model: the light tree.

For a batch of rays at one depth of the light tree:

    I = a C k_a ambient_light
      + sum over lights the feeler reaches of
            [ k_d max(N.L, 0) a C Lc  +  k_s max(R.L, 0)^n Lc ]
      + k_r I(reflected ray)
      + k_t I(refracted ray)

with a = 1 - k_t, C the pigment colour, Lc the light colour (over d^2 for
inverse-square lights) times the feeler's transmittance, N the normal facing
the ray and R the ray direction mirrored about N. POV-Ray's rules are kept
where they change pixels (docs/shading.md, and the notes' sections 3-5):

- a light is skipped where N.L < 1e-10 (no diffuse, no highlight);
- a ray deeper than ``max_depth`` returns black, not the background;
- adaptive depth control (``render.adc_bailout``, POV-Ray's default 1/255):
  a ray's weight is the product of the reflect (for reflected rays) and
  transmit (for refracted, continued and TIR rays) factors along its path,
  and a ray whose weight falls below the bailout returns black without
  being traced; transmission is followed only where transmit > bailout;
- a refraction with ior 1 continues straight *without* using up depth;
- on total internal reflection the mirror ray is added unfiltered and the
  material's own reflection term is skipped;
- feelers ignore refraction; with ``transparent_shadows`` each surface they
  cross multiplies the light by its transmit, otherwise any hit blocks.

Each depth is one vectorised pass; children are traced as new batches. This
is the reference; with the numba backend the renderer grows the same tree a
generation at a time in compiled code (tracer/kernels/tree.py), bit for bit.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np

from .engine import Engine, Hits
from .errors import RenderError
from .offsets import feeler_t_max, offset_distance, spawn_ray
from .plan import Plan
from .spec import LIMITS, MAX_CONTINUATIONS

__all__ = ["Integrator", "PrimaryInfo", "refract", "Conventions", "DOCUMENTED", "CONVENTION_VALUES", "encode",
           "decode"]

NL_MIN = 1e-10  # POV-Ray's EPSILON for the N.L test
MAX_SHADOW_CROSSINGS = 64  # filtered shadows: surfaces a feeler may cross


@dataclasses.dataclass(frozen=True)
class Conventions:
    """Switches of the one shading function: the documented model (docs/shading.md) is the default.

    The suite always shades with :data:`DOCUMENTED`; the other values are the classic
    ways a tracer's light model is written differently, used by the diagnosis to re-shade
    the references' geometry (reports/diagnosis/reshade.py) and by the mutant tracer to
    plant them (tests/mutants/mutant_tracer.py). Only the numpy reference path reads them:
    a non-default value keeps a render off the compiled kernels.

    Attributes
    ----------
    highlight : {'phong', 'blinn'}
        ``max(R.L, 0)^n`` (documented) or Blinn-Phong's ``max(N.H, 0)^n`` with H = normalize(L - D).
    exponent_scale : float
        The highlight exponent is ``shininess * exponent_scale``.
    ambient : {'coloured', 'absent', 'uncoloured', 'absent_in_shadow'}
        ``alpha C ka ambient_light`` (documented); left out; not multiplied by C; or left
        out where no light reaches the point.
    local_weight : {'opacity', 'none', 'all'}
        Ambient and diffuse weighted by alpha = 1 - transmit (documented); not weighted;
        or the highlight weighted too.
    ray_weights : {'documented', 'swapped', 'conserve_energy', 'fresnel'}
        Reflected ray by ``reflect`` and refracted by ``transmit`` (documented); the two
        swapped; transmission scaled by (1 - reflect); or reflection by Schlick's curve
        ``reflect + (1 - reflect)(1 - cos)^5``.
    tir : {'mirror', 'dropped', 'filtered'}
        On total internal reflection the mirror ray is added unfiltered (documented);
        nothing is added; or it is multiplied by transmit.
    ior : {'documented', 'inverted'}
        eta = 1/ior entering (documented) or ior entering.
    encoding : {'linear', 'srgb', 'gamma22'}
        The output values: linear (documented), or encoded by :func:`encode`.
    """

    highlight: str = "phong"
    exponent_scale: float = 1.0
    ambient: str = "coloured"
    local_weight: str = "opacity"
    ray_weights: str = "documented"
    tir: str = "mirror"
    ior: str = "documented"
    encoding: str = "linear"

    def __post_init__(self):
        for name, values in CONVENTION_VALUES.items():
            if getattr(self, name) not in values:
                raise ValueError(f"Conventions.{name} must be one of {', '.join(values)}, not {getattr(self, name)!r}")
        if not (isinstance(self.exponent_scale, int | float) and self.exponent_scale > 0):
            raise ValueError(f"Conventions.exponent_scale must be a positive number, not {self.exponent_scale!r}")

    def changes(self) -> dict:
        """The fields that differ from the documented model: name -> value."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != getattr(DOCUMENTED, f.name)}


# The values each switch takes (the first is the documented one).
CONVENTION_VALUES = {"highlight": ("phong", "blinn"),
                     "ambient": ("coloured", "absent", "uncoloured", "absent_in_shadow"),
                     "local_weight": ("opacity", "none", "all"),
                     "ray_weights": ("documented", "swapped", "conserve_energy", "fresnel"),
                     "tir": ("mirror", "dropped", "filtered"), "ior": ("documented", "inverted"),
                     "encoding": ("linear", "srgb", "gamma22")}
DOCUMENTED = Conventions()


def encode(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """Linear colours (..., 3) encoded for output: ``linear`` unchanged, ``srgb`` (IEC 61966-2-1), ``gamma22``.

    Negative values are clipped to 0 first; values above 1 follow the same curve.
    """
    if encoding == "linear":
        return rgb
    x = np.maximum(np.asarray(rgb, float), 0.0)
    if encoding == "gamma22":
        return x ** (1 / 2.2)
    if encoding == "srgb":
        return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    raise ValueError(f"unknown encoding {encoding!r}")


def decode(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """The inverse of :func:`encode` (for values it can produce)."""
    if encoding == "linear":
        return rgb
    x = np.maximum(np.asarray(rgb, float), 0.0)
    if encoding == "gamma22":
        return x ** 2.2
    if encoding == "srgb":
        return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
    raise ValueError(f"unknown encoding {encoding!r}")


def refract(d: np.ndarray, n: np.ndarray, eta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refracted directions by Snell's law (Heckbert's form, as POV-Ray).

    Parameters
    ----------
    d : (n, 3) float
        Unit incident directions.
    n : (n, 3) float
        Unit normals, either orientation (turned to face the incident ray).
    eta : float or (n,) float
        n_from / n_to.

    Returns
    -------
    t : (n, 3) float
        Unit refracted directions; the mirror direction where ``tir``.
    tir : (n,) bool
        Total internal reflection: ``k < 0``.
    k : (n,) float
        ``1 + eta^2 (c^2 - 1)`` with ``c = -d . n``; never square-rooted when
        negative, so no NaN near the critical angle (catalogue S17).
    """
    # Either side's normal may come in: turn it to face the ray (S17).
    n = np.where((np.einsum("ij,ij->i", d, n) > 0)[:, None], -n, n)
    c = -np.einsum("ij,ij->i", d, n)
    eta = np.broadcast_to(np.asarray(eta, d.dtype), c.shape)
    k = 1.0 + eta * eta * (c * c - 1.0)
    tir = k < 0
    t = eta[:, None] * d + (eta * c - np.sqrt(np.maximum(k, 0.0)))[:, None] * n
    mirror = d + 2.0 * c[:, None] * n
    t = np.where(tir[:, None], mirror, t)
    # Unit by construction, but only to rounding: renormalise (S17: |t| = 1 +- 4 eps).
    return t / np.sqrt(np.einsum("ij,ij->i", t, t))[:, None], tir, k


class PrimaryInfo:
    """Geometry at the primary hits, for AOVs (filled by the depth-1 pass)."""

    def __init__(self, n: int, n_lights: int, dtype):
        self.hits: Hits | None = None
        self.p = np.zeros((n, 3), dtype)
        self.n_out = np.zeros((n, 3), dtype)
        self.lit = np.zeros((n, n_lights))


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


class Integrator:
    """Traces batches of rays through the light tree of one scene.

    Parameters
    ----------
    engine : Engine
    plan : Plan

    Attributes
    ----------
    conventions : Conventions
        The shading switches (:data:`DOCUMENTED` unless a diagnosis or a mutant sets them).
    first_hits : dict, optional
        Geometry that replaces the depth-1 hits (re-shading a reference's geometry):
        ``id`` (n,) object per primary ray (used where the engine hits the same object),
        ``p`` (n, 3) camera-relative points, ``n`` (n, 3) outward normals, optionally
        ``lit`` (n, L) in [0, 1] (the reference's shadow verdicts).
    capture : list, optional
        When a list, the depth-1 highlight terms are appended to it, one tuple per light:
        ``(rows, cos, shininess, weight)`` with rows (m,) into the primary rays, cos and
        shininess (m,), weight (m, 3), so that the highlight is ``weight * cos^(shininess * scale)``.
    """

    conventions: Conventions = DOCUMENTED
    first_hits: dict | None = None
    capture: list | None = None

    def __init__(self, engine: Engine, plan: Plan):
        self.engine = engine
        self.plan = plan
        self.scene = engine.scene
        rs = self.scene.render
        self.max_depth = rs.max_depth
        self.background = np.asarray(rs.background, float)
        self.ambient_light = np.asarray(rs.ambient_light, float)
        self.transparent_shadows = rs.transparent_shadows
        self.lights = [(engine.to_local(np.asarray(l.position)[None])[0], np.asarray(l.color, float),
                        l.falloff == "inverse_square") for l in self.scene.lights]
        self.rays: Counter[str] = Counter()
        self.adc_bailout = float(getattr(rs, "adc_bailout", 1 / 255))
        # Work and time limits of one render (LIMITS): counted over this
        # integrator's life, which ``rays`` (cleared per chunk) is not.
        self.work = 0
        self.t0 = time.perf_counter()

    def _check_limits(self, n: int) -> None:
        self.work += n
        if self.work > LIMITS["render_rays"]:
            raise RenderError(f"{self.scene.source}: the render traced more than {LIMITS['render_rays']} rays "
                              "(the work limit, LIMITS['render_rays']); lower render.max_depth, raise "
                              "render.adc_bailout, or lower the resolution or samples")
        elapsed = time.perf_counter() - self.t0
        if elapsed > LIMITS["render_seconds"]:
            raise RenderError(f"{self.scene.source}: the render ran longer than {LIMITS['render_seconds']} s "
                              "(the time limit, LIMITS['render_seconds']); lower render.max_depth, raise "
                              "render.adc_bailout, or lower the resolution or samples")

    def _weighted(self, weight, j, factor):
        """Rows ``j`` whose child weight ``weight[j] * factor`` reaches the bailout, and those weights."""
        w = weight[j] * factor
        keep = w >= self.adc_bailout
        return j[keep], w[keep], keep

    # ---- shadow feelers ----------------------------------------------------------

    def _transmittance(self, o, d):
        """Light reaching along feelers o + t d, t in (0, 1): (n,) in [0, 1]."""
        eng = self.engine
        t_max = feeler_t_max(eng.dtype)
        self.rays["shadow"] += len(o)
        if not self.transparent_shadows:
            return np.where(eng.occluded(o, d, t_max=t_max), 0.0, 1.0)
        s = np.ones(len(o))
        active = np.arange(len(o))
        target = o + d  # the light
        for _ in range(MAX_SHADOW_CROSSINGS):
            if len(active) == 0:
                break
            h = eng.intersect(o[active], d[active], t_min=0.0, t_max=t_max)
            hit = h.obj >= 0
            k = np.zeros(len(active))
            k[hit] = eng.mat_transmit[h.leaf[hit]]
            s[active[hit]] *= k[hit]
            go = hit & (k > 0)
            if not go.any():
                break
            # Restart past the surface just crossed, towards the same light.
            sub = np.nonzero(go)[0]
            hs = Hits(h.t[sub], h.obj[sub], h.leaf[sub], h.part[sub], h.sign[sub])
            oo, dd = o[active[sub]], d[active[sub]]
            p, n_out, err = eng.surface(hs, oo, dd)
            o_new = spawn_ray(p, n_out, dd, delta=offset_distance(p, hs.t, dd, err))
            active = active[sub]
            o = o.copy()
            d = d.copy()
            o[active] = o_new
            d[active] = target[active] - o_new
            self.rays["shadow"] += len(active)
        return s

    # ---- the light tree ----------------------------------------------------------

    def radiance(self, o, d, depth: int, *, kind: str = "primary", primary: PrimaryInfo | None = None,
                 record: list | None = None, continuations: int = 0, weight: np.ndarray | None = None) -> np.ndarray:
        """Colour (n, 3) float64 arriving along rays o + t d at light-tree depth ``depth``.

        Parameters
        ----------
        o, d : (n, 3) engine dtype, camera-relative
        depth : int
            1 for primary rays; rays deeper than max_depth return black.
        primary : PrimaryInfo, optional
            Filled with hit geometry and per-light transmittance (AOVs).
        record : list of dict, optional
            One node per ray; filled with the light tree (``raycheck probe``).
        weight : (n,) float, optional
            Each ray's adaptive-depth-control weight (1 for primary rays).
        """
        eng = self.engine
        n = len(o)
        color = np.zeros((n, 3))
        if n == 0:
            return color
        if depth > self.max_depth:
            if record is not None:
                for node in record:
                    node.update(note="depth limit: black", color=[0.0, 0.0, 0.0])
            return color
        self.rays[kind] += n
        self._check_limits(n)
        weight = np.ones(n) if weight is None else np.asarray(weight, float)
        # Stage 1: nearest hits; misses see the background.
        hits = eng.intersect(o, d, t_min=0.0)
        hit = hits.obj >= 0
        color[~hit] = self.background
        idx = np.nonzero(hit)[0]
        if primary is not None:
            primary.hits = hits
        if len(idx) == 0:
            self._record_misses(record, hit, color)
            return color
        h = Hits(hits.t[idx], hits.obj[idx], hits.leaf[idx], hits.part[idx], hits.sign[idx])
        oo, dd = o[idx], d[idx]
        # Stage 2: hit records for the winners only.
        p, n_out, err = eng.surface(h, oo, dd)
        if primary is not None and self.first_hits is not None:
            p, n_out = self._given_first_hits(idx, h.obj, p, n_out)
        if primary is not None:
            primary.p[idx] = p
            primary.n_out[idx] = n_out
        leaf = h.leaf
        w_hit = weight[idx]
        mat = eng.mat_table[leaf]  # one gather: colour, then the fields of MATERIAL_FIELDS
        C = mat[:, 0:3]
        ka, kd, ks, shin, kr, kt, ior = (mat[:, 3 + i] for i in range(7))
        alpha = 1.0 - kt
        locals_: list | None = [] if record is not None else None
        # Stages 3 and 4 (ambient, then each light through its feeler): the numpy
        # reference below, or the same formulas compiled (tracer/kernels/shade.py).
        local = self._local_compiled if self._compiled_local(record) else self._local
        D, N, cos_out, Dn, delta, I = local(h, oo, dd, p, n_out, err, mat, primary, idx, locals_)
        conv = self.conventions
        kr_w, kt_w = (kr, kt) if conv.ray_weights == "documented" else self._ray_weights(kr, kt, cos_out)
        # Stage 5: refraction (and total internal reflection), then reflection.
        tir = np.zeros(len(idx), bool)
        if self.plan.refraction:
            # POV-Ray follows transmission only where transmit > adc_bailout.
            tr = np.nonzero((kt_w > 0) & (kt_w > self.adc_bailout))[0]
            if len(tr):
                entering = cos_out[tr] < 0
                eta = np.where(entering, 1.0 / ior[tr], ior[tr])
                if conv.ior == "inverted":
                    eta = np.where(entering, ior[tr], 1.0 / ior[tr])
                straight = ior[tr] == 1.0
                T, tir_all, _ = refract(D[tr], N[tr], eta)
                tir_here = tir_all & ~straight
                tir[tr] = tir_here
                T = np.where(straight[:, None], D[tr], T)
                go = ~tir_here
                if continuations >= MAX_CONTINUATIONS:
                    go &= ~straight
                for sel, same_depth, label in ((go & straight, True, "continuation"), (go & ~straight, False,
                                                                                        "refraction")):
                    j, wj, keep = self._weighted(w_hit, tr[sel], kt_w[tr[sel]])
                    self._record_bailouts(record, idx[tr[sel][~keep]], label)
                    if len(j) == 0:
                        continue
                    dirs = T[sel][keep].astype(eng.dtype)
                    org = spawn_ray(p[j], n_out[j], dirs, delta=delta[j])
                    rec = self._child_records(record, idx[j], label, org, dirs)
                    col = self.radiance(org, dirs, depth if same_depth else depth + 1, kind=label, record=rec,
                                        continuations=continuations + (1 if same_depth else 0), weight=wj)
                    I[j] += kt_w[j, None] * col
                j, wj, keep = self._weighted(w_hit, tr[tir_here], kt_w[tr[tir_here]])
                self._record_bailouts(record, idx[tr[tir_here][~keep]], "total internal reflection")
                if len(j) and conv.tir != "dropped":
                    dirs = Dn[j].astype(eng.dtype)
                    org = spawn_ray(p[j], n_out[j], dirs, delta=delta[j])
                    rec = self._child_records(record, idx[j], "total internal reflection", org, dirs)
                    f_tir = 1.0 if conv.tir == "mirror" else kt_w[j, None]  # "filtered"
                    I[j] += self.radiance(org, dirs, depth + 1, kind="tir", record=rec, weight=wj) * f_tir
        if self.plan.reflection:
            j0 = np.nonzero((kr_w > 0) & ~tir)[0]
            j, wj, keep = self._weighted(w_hit, j0, kr_w[j0])
            self._record_bailouts(record, idx[j0[~keep]], "reflection")
            if len(j):
                dirs = Dn[j].astype(eng.dtype)
                org = spawn_ray(p[j], n_out[j], dirs, delta=delta[j])
                rec = self._child_records(record, idx[j], "reflection", org, dirs)
                I[j] += kr_w[j, None] * self.radiance(org, dirs, depth + 1, kind="reflection", record=rec,
                                                    weight=wj)
        color[idx] = I
        if record is not None:
            self._record(record, idx, h, p, n_out, N, locals_, color, ka, alpha, C, kr, kt)
            self._record_misses(record, hit, color)
        return color

    # ---- local shading: ambient and direct light (stages 3-4) -------------------------

    def _local(self, h, oo, dd, p, n_out, err, mat, primary, idx, locals_):
        """Ambient plus every light's diffuse and highlight at hits ``h`` (numpy reference).

        Returns D (unit ray directions), N (normals facing the ray), cos_out,
        Dn (mirror directions), delta (offsets) and I (n, 3), the local colour.
        """
        eng = self.engine
        dd64 = dd.astype(float, copy=False)
        D = dd64 / np.sqrt(_dot(dd64, dd64))[:, None]
        n64 = n_out.astype(float, copy=False)
        cos_out = _dot(n64, D)
        N = np.where((cos_out > 0)[:, None], -n64, n64)  # facing the ray
        C = mat[:, 0:3]
        ka, kd, ks, shin, kr, kt, ior = (mat[:, 3 + i] for i in range(7))
        alpha = 1.0 - kt
        conv = self.conventions
        # Stage 3: ambient.
        I = (alpha * ka)[:, None] * C * self.ambient_light
        alpha_d, shin_e, amb, any_lit = alpha, shin, None, None
        if conv != DOCUMENTED:
            alpha_d = alpha if conv.local_weight != "none" else np.ones_like(alpha)
            shin_e = shin * conv.exponent_scale
            I = self._ambient(alpha_d, ka, C)
            if conv.ambient == "absent_in_shadow":
                amb, I, any_lit = I, np.zeros_like(I), np.zeros(len(idx), bool)
        delta = offset_distance(p, h.t, dd, err)
        Dn = D - 2.0 * _dot(D, N)[:, None] * N  # mirror direction, unit
        # Stage 4: each light, through its shadow feeler.
        for k, (q, lc, inv_sq) in enumerate(self.lights):
            L = q.astype(float) - p.astype(float, copy=False)
            dist = np.sqrt(_dot(L, L))
            with np.errstate(invalid="ignore", divide="ignore"):
                Lh = L / dist[:, None]
            nl = _dot(N, Lh)
            facing = nl >= NL_MIN
            need = facing & ((kd > 0) | (ks > 0)) if self.plan.shade_only_lit_terms else facing.copy()
            if (primary is not None and "lit" in self.plan.aovs) or amb is not None:
                need = facing.copy()
            s = np.zeros(len(idx))
            s[facing] = 1.0
            if self.plan.feel_lights[k] and need.any():
                j = np.nonzero(need)[0]
                Lj = Lh[j].astype(eng.dtype)
                origin = spawn_ray(p[j], n_out[j], Lj, delta=delta[j])
                s[j] = self._transmittance(origin, q[None, :] - origin)
            if primary is not None and self.first_hits is not None and self.first_hits.get("lit") is not None:
                ref_lit = np.asarray(self.first_hits["lit"], float)[idx, k]  # the reference's verdict
                # A verdict (lit or not); with filtered shadows the amount is our feeler's.
                s = np.where(facing, s * (ref_lit > 0) if self.transparent_shadows else ref_lit, 0.0)
            if any_lit is not None:
                any_lit |= facing & (s > 0)
            if primary is not None:
                primary.lit[idx, k] = np.where(facing, s, 0.0)
            lcs = lc[None, :] * s[:, None]
            if inv_sq:
                lcs = lcs / (dist * dist)[:, None]
            diff = np.where(facing, kd * nl, 0.0)[:, None] * alpha_d[:, None] * C * lcs
            c = _dot(Dn, Lh)
            if conv.highlight == "blinn":
                hv = Lh - D
                c = _dot(N, hv / np.sqrt(_dot(hv, hv))[:, None])
            spec_w = np.zeros(len(idx))
            lit_hl = np.nonzero(facing & (c > 0) & (ks > 0))[0]  # the power only where a highlight can be
            with np.errstate(over="ignore", under="ignore"):
                spec_w[lit_hl] = ks[lit_hl] * np.power(c[lit_hl], shin_e[lit_hl])
            if conv.local_weight == "all":
                spec_w = spec_w * alpha
            if primary is not None and self.capture is not None:
                w = (ks * (alpha if conv.local_weight == "all" else 1.0))[lit_hl, None] * lcs[lit_hl]
                self.capture.append((idx[lit_hl], c[lit_hl], shin[lit_hl], w))
            spec = spec_w[:, None] * lcs
            I += diff + spec
            if locals_ is not None:
                locals_.append((k, s, diff, spec))
        if amb is not None:
            I += amb * any_lit[:, None]
        return D, N, cos_out, Dn, delta, I

    # ---- convention switches (Conventions; the numpy path only) ---------------------

    def _ambient(self, alpha, ka, C):
        """The ambient term (n, 3) under ``self.conventions`` (alpha as weighted by local_weight)."""
        conv = self.conventions
        if conv.ambient == "absent":
            return np.zeros_like(C)
        colour = np.ones_like(C) if conv.ambient == "uncoloured" else C
        return (alpha * ka)[:, None] * colour * self.ambient_light

    def _ray_weights(self, kr, kt, cos_out):
        """The reflected and refracted rays' weights (n,) under ``self.conventions.ray_weights``."""
        rule = self.conventions.ray_weights
        if rule == "swapped":
            return kt, kr
        if rule == "conserve_energy":
            return kr, kt * (1.0 - kr)
        if rule == "fresnel":  # Schlick's curve with reflect as the normal-incidence reflectance
            c = np.minimum(np.abs(cos_out), 1.0)
            return np.where(kr > 0, kr + (1.0 - kr) * (1.0 - c) ** 5, 0.0), kt
        raise ValueError(f"unknown ray_weights {rule!r}")

    def _given_first_hits(self, idx, obj, p, n_out):
        """Depth-1 points and normals replaced by ``self.first_hits`` where it hits the same object."""
        fh = self.first_hits
        u = np.asarray(fh["id"])[idx] == obj
        if not u.any():
            return p, n_out
        p, n_out = p.copy(), n_out.copy()
        p[u] = np.asarray(fh["p"])[idx[u]].astype(p.dtype)
        n_out[u] = np.asarray(fh["n"])[idx[u]].astype(n_out.dtype)
        return p, n_out

    def _compiled_local(self, record) -> bool:
        # The kernels mirror float64 numpy bit for bit; probes (records) keep the reference.
        return (record is None and self.engine.backend == "numba" and self.engine.dtype == np.float64
                and self.conventions == DOCUMENTED and self.first_hits is None and self.capture is None)

    def _local_compiled(self, h, oo, dd, p, n_out, err, mat, primary, idx, locals_):
        from .kernels.shade import local_shading

        return local_shading(self, h, oo, dd, p, n_out, err, mat, primary, idx)

    # ---- light-tree records (probe) ----------------------------------------------

    def _child_records(self, record, rows, label, origins=None, directions=None):
        if record is None:
            return None
        out = []
        for a, r in enumerate(rows):
            node = {"kind": label, "children": []}
            if origins is not None:
                node["origin"] = self.engine.to_world(origins[a][None].astype(float))[0].tolist()
                node["direction"] = directions[a].astype(float).tolist()
            record[r].setdefault("children", []).append(node)
            out.append(node)
        return out

    def _record_bailouts(self, record, rows, label):
        if record is None:
            return
        for r in rows:
            record[r].setdefault("children", []).append(
                {"kind": label, "children": [], "note": "adc bailout (weight below render.adc_bailout): black",
                 "color": [0.0, 0.0, 0.0]})

    def _record_misses(self, record, hit, color):
        if record is None:
            return
        for r in np.nonzero(~hit)[0]:
            record[r].update(hit=None, color=color[r].tolist(), note="miss: background")

    def _record(self, record, idx, h, p, n_out, N, locals_, color, ka, alpha, C, kr, kt):
        eng = self.engine
        for a, r in enumerate(idx):
            node = record[r]
            node["hit"] = {"t": float(h.t[a]), "point": eng.to_world(p[a][None].astype(float))[0].tolist(),
                           "normal": n_out[a].astype(float).tolist(), "object": int(h.obj[a]),
                           "object_name": eng.objects[int(h.obj[a])].node.name, "leaf": int(h.leaf[a])}
            node["ambient"] = (alpha[a] * ka[a] * C[a] * self.ambient_light).tolist()
            node["lights"] = [{"light": k, "transmittance": float(s[a]), "diffuse": diff[a].tolist(),
                               "specular": spec[a].tolist()} for k, s, diff, spec in locals_]
            node["reflect"] = float(kr[a])
            node["transmit"] = float(kt[a])
            node["color"] = color[r].tolist()
            node.setdefault("children", [])
