r"""Counterfactual re-shading: name the shading convention a tracer uses.

When a scene's shading gate fails while its geometry gates pass, the tracer
sees the same surfaces as the reference and lights them differently. This
module re-shades the *reference's* geometry with raycheck's one shading
function (``tracer.shading.Integrator``) under each classic alternative
convention (``tracer.shading.Conventions``) and each pair of them, and asks
which one the tracer's image matches.

What is re-shaded
    The reference oracle's first hits: its P and N per pixel (used where our
    engine hits the same object there, which the geometry gates have just
    confirmed) and its shadow verdicts from the tracer's hit points (``lit``).
    The light tree below the first hit (mirror, refraction and TIR rays and
    their feelers) is re-traced by raycheck's own engine from the reference's
    first hit: no reference gives a whole light tree, and the geometry gates
    say the two engines agree.

Explains
    An alternative *explains* the failure when the tracer's image is within
    the shading gate's per-pixel tolerance of the alternative's image on at
    least :data:`EXPLAINS` of the failing pixels, and stays within it on at
    least :data:`KEPT` of the pixels that passed. Singles are tried first;
    pairs only where no single explains, or where a pair leaves less than half
    of the best single's unexplained pixels and breaks no more passing ones.
    The search re-shades a fixed sample of the pixels (all failing ones up to
    :data:`FAILING_SAMPLE`, and :data:`PASSING_SAMPLE` passing ones); the
    winner is re-shaded whole and must explain on every pixel. Nothing is guessed: when no
    alternative explains, :func:`explain_shading` returns ``None`` and the
    likely causes are what the other rules say.

Highlight exponents are fitted: the depth-1 highlight terms of a re-shade are
captured (``Integrator.capture``) and the exponent scale is found by a 1-D
search on its logarithm (least squares on the pixels lit by their own local
terms only), then the image is re-shaded with it.

Cost: every re-shade after the first reuses the first one's intersections
where the rays are the same bits (a memo on the engine), so an alternative
that does not move rays costs its shading arithmetic only
(``benchmarks/bench_reshade.py`` measures it per scene).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from raycheck.reference import metrics
from raycheck.reports.gates.shading import shading_errors
from raycheck.tracer import Engine, make_plan
from raycheck.tracer.render import pixel_rays
from raycheck.tracer.shading import DOCUMENTED, Conventions, Integrator, PrimaryInfo, decode, encode

__all__ = ["ALTERNATIVES", "Alternative", "Explanation", "explain_shading", "reshade", "relevant_alternatives",
           "DOCS_PAGE", "EXPLAINS"]

EXPLAINS = 0.95  # fraction of the failing pixels the alternative must match
KEPT = 0.99  # fraction of the passing pixels it must still match (the gate itself allows 0.1% outliers)
MIN_FAILING = 10  # fewer failing pixels than this: too few to name a convention
BASELINE = 0.99  # the documented re-shade must reproduce the reference on this fraction of the sample
PASSING_SAMPLE = 600  # passing pixels re-shaded during the search (the kept fraction is a rate)
FAILING_SAMPLE = 1200  # failing pixels re-shaded during the search; the winner is checked on all of them
DOCS_PAGE = "docs/shading.md"
LABELS = {"povray": "POV-Ray", "mitsuba": "Mitsuba"}
GEOMETRY_GATES = ("hits", "objects", "positions", "depth", "normals", "shadows", "csg", "csg_tlists")


@dataclass(frozen=True)
class Alternative:
    """One classic convention: the switches it sets, the words for the author, the docs anchor.

    ``group`` names the switch it sets (a pair never sets one switch twice); ``fit`` means the
    highlight exponent is fitted for it.
    """

    key: str
    group: str
    changes: dict
    words: str
    anchor: str
    fit: bool = False


ALTERNATIVES: tuple[Alternative, ...] = (
    Alternative("blinn", "highlight", {"highlight": "blinn"},
                "the highlight uses the half-vector (Blinn-Phong, (N.H)^n with H = normalize(L - D)) instead of "
                "Phong's reflection vector, (R.L)^n", "shading-highlight", fit=True),
    Alternative("exponent", "highlight", {},
                "the highlight exponent differs from the material's shininess", "shading-highlight", fit=True),
    Alternative("ambient_absent", "ambient", {"ambient": "absent"},
                "the ambient term is left out (alpha*C*ambient*ambient_light)", "shading-ambient"),
    Alternative("ambient_uncoloured", "ambient", {"ambient": "uncoloured"},
                "the ambient term is not multiplied by the colour (ambient*ambient_light instead of "
                "alpha*C*ambient*ambient_light)", "shading-ambient"),
    Alternative("ambient_absent_in_shadow", "ambient", {"ambient": "absent_in_shadow"},
                "the ambient term is left out where no light reaches the point (in shadow it must stay)",
                "shading-ambient"),
    Alternative("local_unweighted", "local_weight", {"local_weight": "none"},
                "ambient and diffuse are not weighted by (1 - transmit) on transparent surfaces",
                "shading-opacity"),
    Alternative("highlight_weighted", "local_weight", {"local_weight": "all"},
                "the highlight is weighted by (1 - transmit) too (it must be coloured by the light only, "
                "not scaled by the opacity)", "shading-opacity"),
    Alternative("weights_swapped", "ray_weights", {"ray_weights": "swapped"},
                "the reflected ray is weighted by transmit and the refracted ray by reflect (the two weights "
                "are swapped)", "shading-weights"),
    Alternative("conserve_energy", "ray_weights", {"ray_weights": "conserve_energy"},
                "the refracted ray is weighted by transmit*(1 - reflect) (energy conservation) instead of "
                "transmit", "shading-weights"),
    Alternative("fresnel", "ray_weights", {"ray_weights": "fresnel"},
                "reflection follows a Fresnel (Schlick) curve, reflect + (1 - reflect)(1 - cos)^5, instead of "
                "the constant reflect", "shading-weights"),
    Alternative("tir_dropped", "tir", {"tir": "dropped"},
                "total internal reflection adds nothing (the mirror ray must be traced and added unfiltered)",
                "shading-tir"),
    Alternative("tir_filtered", "tir", {"tir": "filtered"},
                "the total-internal-reflection ray is multiplied by transmit (it must be added unfiltered)",
                "shading-tir"),
    Alternative("ior_inverted", "ior", {"ior": "inverted"},
                "the ior is inverted: eta = ior entering the object (it must be 1/ior entering, ior leaving)",
                "shading-refraction"),
    Alternative("srgb", "encoding", {"encoding": "srgb"},
                "the output is sRGB-encoded (write the linear values)", "shading-output"),
    Alternative("gamma22", "encoding", {"encoding": "gamma22"},
                "the output is gamma-encoded, x^(1/2.2) (write the linear values)", "shading-output"),
)
BY_KEY = {a.key: a for a in ALTERNATIVES}


@dataclass
class Explanation:
    """The convention that explains a shading failure.

    Attributes
    ----------
    keys : tuple of str
        The alternatives (ALTERNATIVES keys), one or two.
    conventions : Conventions
        The switches they set (with the fitted exponent scale).
    explained : float
        Fraction of the failing pixels the alternative's image matches.
    kept : float
        Fraction of the passing pixels it still matches.
    failing : int
        Failing pixels (within the shading gate's region).
    reference : str
    image : (rows, cols, 3) float
        The re-shaded image under the alternative (as the tracer would write it).
    tried : int
        Re-shades tried.
    seconds : float
    """

    keys: tuple
    conventions: Conventions
    explained: float
    kept: float
    failing: int
    reference: str
    image: np.ndarray = field(repr=False)
    tried: int = 0
    seconds: float = 0.0

    def line(self) -> str:
        """The likely-cause line: the convention in words, how much it explains, the docs anchor."""
        parts = []
        for k in self.keys:
            a = BY_KEY[k]
            w = a.words
            if a.fit:
                m = self.conventions.exponent_scale
                w += f" (fitted exponent: {m:.3g} x shininess)" if k == "blinn" else f": {m:.3g} x shininess"
            parts.append(w)
        anchors = ", ".join(dict.fromkeys(f"{DOCS_PAGE}#{BY_KEY[k].anchor}" for k in self.keys))
        ref = LABELS.get(self.reference, self.reference)
        return (f"shading convention: {'; and '.join(parts)}: re-shading {ref}'s geometry this way "
                f"matches {100 * self.explained:.1f}% of the {self.failing} failing pixels (see {anchors})")

    def record(self) -> dict:
        """The JSON record's entry (metrics.reshade)."""
        return {"alternatives": list(self.keys), "conventions": self.conventions.changes(),
                "explained": self.explained, "kept": self.kept, "failing_pixels": self.failing,
                "reference": self.reference, "tried": self.tried, "seconds": self.seconds,
                "docs": [f"{DOCS_PAGE}#{BY_KEY[k].anchor}" for k in self.keys]}


# ---- the scene's materials: which alternatives can change its image -----------------------------


def _materials(scene) -> list:
    return [l.material for ob in scene.objects for l in ob.leaves()]


def relevant_alternatives(scene) -> list[str]:
    """Keys of the alternatives that can change this scene's image (by its materials and lights)."""
    mats = _materials(scene)
    lights = bool(scene.lights)
    amb_light = float(np.max(scene.render.ambient_light)) > 0
    spec = lights and any(m.specular > 0 for m in mats)
    ambient = amb_light and any(m.ambient > 0 for m in mats)
    transparent = [m for m in mats if m.transmit > 0]
    refracting = any(m.ior != 1.0 for m in transparent)
    out = []
    for a in ALTERNATIVES:
        ok = {"blinn": spec, "exponent": spec, "ambient_absent": ambient,
              "ambient_uncoloured": ambient and any(tuple(m.color) != (1.0, 1.0, 1.0) for m in mats if m.ambient > 0),
              "ambient_absent_in_shadow": ambient and lights,
              "local_unweighted": any(m.ambient > 0 or m.diffuse > 0 for m in transparent),
              "highlight_weighted": spec and any(m.specular > 0 for m in transparent),
              "weights_swapped": any(m.reflect != m.transmit for m in mats if m.reflect > 0 or m.transmit > 0),
              "conserve_energy": any(m.reflect > 0 for m in transparent),
              "fresnel": any(0 < m.reflect < 1 for m in mats),
              "tir_dropped": refracting, "tir_filtered": refracting, "ior_inverted": refracting,
              "srgb": True, "gamma22": True}[a.key]
        if ok:
            out.append(a.key)
    return out


# ---- re-shading -------------------------------------------------------------------------------


def _key(x):
    if isinstance(x, np.ndarray):
        return (x.dtype.str, x.shape, hashlib.blake2b(np.ascontiguousarray(x).view(np.uint8), digest_size=16).digest())
    if hasattr(x, "t") and hasattr(x, "obj"):  # Hits
        return tuple(_key(getattr(x, f)) for f in ("t", "obj", "leaf", "part", "sign"))
    if isinstance(x, list | tuple):
        return tuple(_key(v) for v in x)
    return x


def memo_engine(eng: Engine) -> Engine:
    """The engine with intersect, occluded and surface memoised on their arguments' bits (read-only results).

    Re-shades under conventions that do not move rays trace the same batches again: those are looked up.
    Only the numpy backend gains from it: the compiled intersection is cheaper than hashing its arguments.
    """
    if eng.backend != "numpy":
        return eng
    cache: dict = {}
    for name in ("intersect", "occluded", "surface"):
        fn = getattr(eng, name)

        def wrapped(*args, _fn=fn, _name=name, **kw):
            k = (_name, _key(args), tuple(sorted((a, _key(v)) for a, v in kw.items())))
            if k not in cache:
                cache[k] = _fn(*args, **kw)
            return cache[k]

        setattr(eng, name, wrapped)
    return eng


def reshade(scene, conventions: Conventions = DOCUMENTED, geometry: dict | None = None, *,
            engine: Engine | None = None, capture: list | None = None, pixels: np.ndarray | None = None,
            rays: tuple | None = None) -> np.ndarray:
    """The scene shaded under ``conventions`` at the pixel centres: (rows, cols, 3), encoded as they say.

    With ``pixels`` ((m,) flat row-major indices), only those pixels: (m, 3); ``rays`` may give
    their primary rays (origins, directions), as :func:`pixel_rays` would.

    Parameters
    ----------
    geometry : dict, optional
        The reference's first hits: ``id`` (rows, cols) int, ``P`` and ``N`` (rows, cols, 3) world
        points and outward normals, optionally ``lit`` (rows, cols, L) in [0, 1]. Without it, the
        engine's own first hits are shaded.
    engine : Engine, optional
        A numpy-backend engine of the scene to reuse (e.g. :func:`memo_engine`'s).
    capture : list, optional
        Filled with the depth-1 highlight terms (see ``Integrator.capture``).
    """
    eng = engine if engine is not None else Engine(scene)
    integ = Integrator(eng, make_plan(scene))
    integ.conventions = conventions
    integ.capture = capture
    nc, nr = scene.camera.resolution
    sel = slice(None) if pixels is None else np.asarray(pixels)
    if rays is None:
        o, d = pixel_rays(scene, 0, nc * nr, samples=1)
        o, d = o[sel], d[sel]
    else:
        o, d = rays
    if geometry is not None:
        fh = {"id": np.asarray(geometry["id"]).reshape(-1)[sel],
              "p": eng.to_local(np.asarray(geometry["P"], float).reshape(-1, 3)[sel]),
              "n": np.asarray(geometry["N"], float).reshape(-1, 3)[sel]}
        if geometry.get("lit") is not None:
            fh["lit"] = np.asarray(geometry["lit"], float).reshape(nc * nr, -1)[sel]
        integ.first_hits = fh
    info = PrimaryInfo(len(o), len(scene.lights), eng.dtype)
    col = integ.radiance(eng.to_local(o), d.astype(eng.dtype, copy=False), 1, primary=info)
    return encode(col if pixels is not None else col.reshape(nr, nc, 3), conventions.encoding)


# ---- the search ------------------------------------------------------------------------------------


def _vec(frame, g):
    if all(f"{g}.{c}" in frame for c in "XYZ"):
        return np.stack([np.asarray(frame[f"{g}.{c}"], float) for c in "XYZ"], -1)
    return None


def _rgb(frame):
    if frame is not None and all(c in frame for c in "RGB"):
        return np.stack([np.asarray(frame[c], float) for c in "RGB"], -1)
    return None


def _geometry(scene, ref: dict) -> dict | None:
    p, n = _vec(ref, "P"), _vec(ref, "N")
    if p is None or n is None or "id" not in ref:
        return None
    geo = {"id": np.asarray(ref["id"]), "P": p, "N": n}
    if scene.lights and all(f"lit.{k}" in ref for k in range(len(scene.lights))):
        geo["lit"] = np.stack([np.asarray(ref[f"lit.{k}"], float) for k in range(len(scene.lights))], -1)
    return geo


def _plain_pixels(scene, ids: np.ndarray) -> np.ndarray:
    """Pixels whose object is lit by its own local terms only (no reflection, no transmission)."""
    plain = np.array([all(l.material.reflect == 0 and l.material.transmit == 0 for l in ob.leaves())
                      for ob in scene.objects] + [False])
    return plain[np.where(ids >= 0, ids, len(scene.objects))]


class _Search:
    """One scene's re-shades of a set of pixels, cached by conventions; scores against the tracer's image.

    ``pixels`` (m,) are flat indices; ``tracer`` (m, 3) the tracer's colours there.
    """

    def __init__(self, scene, reference, tracer, geometry, pixels, engine=None):
        self.scene, self.reference = scene, reference
        self.tracer, self.pixels = tracer, pixels
        self.geometry = geometry
        self.eng = engine if engine is not None else memo_engine(Engine(scene))
        self.images: dict = {}
        self.tried = 0
        self.plain = _plain_pixels(scene, np.asarray(geometry["id"]).reshape(-1)[pixels])
        nc, nr = scene.camera.resolution
        o, d = pixel_rays(scene, 0, nc * nr, samples=1)
        self.rays = (o[pixels], d[pixels])

    def linear(self, conv: Conventions) -> np.ndarray:
        """The re-shade (m, 3) under ``conv`` before its encoding (cached, with its highlight terms)."""
        return self._shade(conv)[0]

    def _shade(self, conv: Conventions):
        lin = dataclasses.replace(conv, encoding="linear")
        if lin not in self.images:
            self.tried += 1
            cap: list = []
            self.images[lin] = (reshade(self.scene, lin, self.geometry, engine=self.eng, capture=cap,
                                        pixels=self.pixels, rays=self.rays), cap)
        return self.images[lin]

    def image(self, conv: Conventions) -> np.ndarray:
        return encode(self.linear(conv), conv.encoding)

    def units(self, img) -> np.ndarray:
        return shading_errors(self.scene, self.reference, self.tracer, img)[0]

    def fit_exponent(self, conv: Conventions) -> Conventions:
        """``conv`` with the exponent scale that best fits the tracer's highlights (1-D search on log2)."""
        base_conv = dataclasses.replace(conv, exponent_scale=1.0, encoding="linear")
        img, cap = self._shade(base_conv)
        if not cap:
            return dataclasses.replace(conv, exponent_scale=1.0)
        rows = np.concatenate([c[0] for c in cap])
        cos = np.concatenate([c[1] for c in cap])
        shin = np.concatenate([c[2] for c in cap])
        w = np.concatenate([c[3] for c in cap])
        keep = self.plain[rows] & (cos > 0)
        rows, cos, shin, w = rows[keep], cos[keep], shin[keep], w[keep]
        if len(rows) < 5:
            return dataclasses.replace(conv, exponent_scale=1.0)
        pix, inv = np.unique(rows, return_inverse=True)
        target = decode(self.tracer[pix], conv.encoding)
        lc = np.log(cos)

        def model(m):
            s = np.zeros((len(pix), 3))
            np.add.at(s, inv, w * np.exp(shin * m * lc)[:, None])
            return s

        base = img[pix] - model(1.0)

        def loss(log2m):
            return float(np.sum((target - base - model(2.0 ** log2m)) ** 2))

        grid = np.arange(-3.0, 4.0001, 0.125)
        vals = [loss(g) for g in grid]
        i = int(np.argmin(vals))
        lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
        g = (np.sqrt(5) - 1) / 2  # golden-section refinement inside the bracket
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        fa, fb = loss(a), loss(b)
        for _ in range(30):
            if fa < fb:
                hi, b, fb = b, a, fa
                a = hi - g * (hi - lo)
                fa = loss(a)
            else:
                lo, a, fa = a, b, fb
                b = lo + g * (hi - lo)
                fb = loss(b)
        m = float(2.0 ** ((lo + hi) / 2))
        if abs(np.log(m)) < np.log(1.005):
            m = 1.0
        return dataclasses.replace(conv, exponent_scale=m)

    def conventions_for(self, keys) -> Conventions | None:
        changes: dict = {}
        for k in keys:
            changes.update(BY_KEY[k].changes)
        conv = dataclasses.replace(DOCUMENTED, **changes)
        if any(BY_KEY[k].fit for k in keys):
            conv = self.fit_exponent(conv)
            if "exponent" in keys and conv.exponent_scale == 1.0:
                return None  # the fitted exponent is the documented one: nothing to name
        return conv


def _region(tracer_ids, ref_ids) -> np.ndarray:
    band = metrics.boundary_band(tracer_ids) | metrics.boundary_band(ref_ids)
    return ~band & (tracer_ids >= 0) & (ref_ids >= 0) & (tracer_ids == ref_ids)


def explain_shading(scene, ours: dict, refs: dict, failed: list[str], *,
                    candidates: list[str] | None = None) -> Explanation | None:
    """The alternative convention (one, or a pair) that explains a failed shading gate; None if none does.

    Parameters
    ----------
    ours : dict of (rows, cols) arrays
        The tracer's frame (R, G, B, id).
    refs : dict
        ``"povray"`` / ``"mitsuba"`` frames with the oracle's geometry (P, N, id), its shaded
        render (R, G, B) and optionally lit.K (its shadow verdicts).
    failed : list of str
        Failed gate keys. Only ``shading[REF]`` with every geometry gate of REF passed is explained.
    candidates : list of str, optional
        Restrict the search to these ALTERNATIVES keys (default: those relevant to the scene).
    """
    t0 = time.perf_counter()
    if int(scene.render.samples) != 1:
        return None  # the references shade pixel centres only
    for name in ("povray", "mitsuba"):
        if f"shading[{name}]" not in failed or any(f"{g}[{name}]" in failed for g in GEOMETRY_GATES):
            continue
        ref = refs.get(name)
        tracer, ref_rgb = _rgb(ours), _rgb(ref)
        geo = _geometry(scene, ref) if ref is not None else None
        if tracer is None or ref_rgb is None or geo is None or "id" not in ours:
            continue
        region = _region(np.asarray(ours["id"]), geo["id"])
        found = _explain(scene, name, tracer, ref_rgb, geo, region, candidates)
        if found is not None:
            found.seconds = time.perf_counter() - t0
            return found
    return None


def _explain(scene, name, tracer, ref_rgb, geo, region, candidates) -> Explanation | None:
    fail_map = region & (shading_errors(scene, name, tracer, ref_rgb)[0] > 1.0)
    n_fail = int(fail_map.sum())
    if n_fail < MIN_FAILING:
        return None
    # A fixed sample of the failing and of the passing pixels; the winner is checked on all of them.
    rng = np.random.default_rng(0)
    flat_fail = np.flatnonzero(fail_map)
    flat_pass = np.flatnonzero(region & ~fail_map)
    if len(flat_fail) > FAILING_SAMPLE:
        flat_fail = np.sort(rng.choice(flat_fail, FAILING_SAMPLE, replace=False))
    if len(flat_pass) > PASSING_SAMPLE:
        flat_pass = np.sort(rng.choice(flat_pass, PASSING_SAMPLE, replace=False))
    pixels = np.concatenate([flat_fail, flat_pass])
    order = np.argsort(pixels)
    pixels = pixels[order]
    failing = (np.arange(len(pixels)) < len(flat_fail))[order]
    passing = ~failing
    tracer_px = tracer.reshape(-1, 3)[pixels]
    search = _Search(scene, name, tracer_px, geo, pixels)
    base = search.image(DOCUMENTED)
    # The documented re-shade must reproduce the reference itself, else nothing can be compared.
    if np.mean(shading_errors(scene, name, base, ref_rgb.reshape(-1, 3)[pixels])[0] <= 1.0) < BASELINE:
        return None
    keys = [k for k in (candidates or relevant_alternatives(scene)) if k in BY_KEY]

    def score(img):
        ok = search.units(img) <= 1.0
        return float(ok[failing].mean()), float(ok[passing].mean()) if passing.any() else 1.0, failing & ~ok

    results: dict = {}
    effect: dict = {}
    alone: dict = {}  # key -> (m,) bool: the pixels the alternative alone brings within tolerance
    for k in keys:
        conv = search.conventions_for((k,))
        if conv is None:
            continue
        img = search.image(conv)
        effect[k] = np.abs(img - base).max(-1) > 1e-6
        alone[k] = search.units(img) <= 1.0
        if not (effect[k] & failing).any():
            continue
        results[(k,)] = (conv, img, *score(img))

    def explains(r):
        return r[2] >= EXPLAINS and r[3] >= KEPT

    def best(rs):
        return max(rs.items(), key=lambda kv: (kv[1][2], kv[1][3], -len(kv[0]))) if rs else None

    single = best({k: r for k, r in results.items() if explains(r)})
    left = int(single[1][4].sum()) if single else n_fail
    if single is None or left > 0:
        pairs = {}
        for a, b in itertools.combinations([k for k in keys if k in effect], 2):
            if BY_KEY[a].group == BY_KEY[b].group:
                continue
            if single is not None and single[0][0] not in (a, b):
                continue
            if single is None:
                cover, need = effect[a] | effect[b], failing
                if (need & ~cover).sum() > (1 - EXPLAINS) * need.sum():
                    continue  # neither alternative alone changes these pixels: the pair will not either
                # Where only one of the two changes a failing pixel, that one alone must explain it
                # (not for an output encoding, which acts on every value the other one makes).
                encoding = "encoding" in (BY_KEY[a].group, BY_KEY[b].group)
                if not encoding and any((failing & effect[x] & ~effect[y]).sum() > 0
                       and (alone[x] & failing & effect[x] & ~effect[y]).sum()
                       < 0.9 * (failing & effect[x] & ~effect[y]).sum() for x, y in ((a, b), (b, a))):
                    continue
            else:  # the second must change at least half of what the first leaves unexplained
                need = single[1][4]
                if (need & effect[b if a == single[0][0] else a]).sum() < 0.5 * need.sum():
                    continue
            conv = search.conventions_for((a, b))
            if conv is None:
                continue
            img = search.image(conv)
            pairs[(a, b)] = (conv, img, *score(img))
        pair = best({k: r for k, r in pairs.items() if explains(r)})
        if pair is not None and (single is None or (int(pair[1][4].sum()) < 0.5 * left
                                                    and pair[1][3] >= single[1][3])):
            single = pair
    if single is None:
        return None
    keys_, (conv, *_) = single
    # The whole image, for the report; and the verdict on every failing and passing pixel.
    full, explained, kept, miss = _verdict(scene, name, tracer, geo, conv, fail_map, region, search.eng)
    if explained < EXPLAINS or kept < KEPT:
        return None
    tried = search.tried + 1
    if len(keys_) == 1 and miss.sum() >= 3:
        # A second convention may show only on pixels the sample left out: search the pairs on those.
        better = _second(scene, name, tracer, geo, keys_[0], keys, effect, miss, flat_pass, search.eng)
        tried += better[1]
        if better[0] is not None:
            pair_conv, pair_keys = better[0]
            f2, e2, k2, _ = _verdict(scene, name, tracer, geo, pair_conv, fail_map, region, search.eng)
            tried += 1
            if e2 > explained and k2 >= kept:
                keys_, conv, full, explained, kept = pair_keys, pair_conv, f2, e2, k2
    return Explanation(keys_, conv, explained, kept, n_fail, name, full, tried=tried)


def _verdict(scene, name, tracer, geo, conv, fail_map, region, eng):
    """The whole re-shaded image, the explained and kept fractions on every pixel, and the unexplained ones."""
    full = reshade(scene, conv, geo, engine=eng)
    ok = shading_errors(scene, name, tracer, full)[0] <= 1.0
    passing = region & ~fail_map
    return full, float(ok[fail_map].mean()), float(ok[passing].mean()) if passing.any() else 1.0, fail_map & ~ok


def _second(scene, name, tracer, geo, first, keys, effect, miss, flat_pass, eng):
    """((conventions, keys) of the pair with ``first`` that best explains the ``miss`` pixels, or None; re-shades)."""
    pixels = np.union1d(np.flatnonzero(miss), flat_pass)
    search = _Search(scene, name, tracer.reshape(-1, 3)[pixels], geo, pixels, engine=eng)
    on_miss = miss.reshape(-1)[pixels]
    best, best_score = None, (0.5, KEPT)
    for b in keys:
        if b == first or BY_KEY[b].group == BY_KEY[first].group or b not in effect:
            continue
        if not effect[b].any():
            continue  # it changes no pixel of the search sample
        pair = tuple(k for k in (k.key for k in ALTERNATIVES) if k in (first, b))
        conv = search.conventions_for(pair)
        if conv is None:
            continue
        ok = search.units(search.image(conv)) <= 1.0
        score = (float(ok[on_miss].mean()), float(ok[~on_miss].mean()) if (~on_miss).any() else 1.0)
        if score[0] > best_score[0] and score[1] >= KEPT:
            best, best_score = (conv, pair), score
    return best, search.tried
