r"""Likely causes: a small rule table that reads the pattern of a failure and names the classic bug.

Each rule is a pure function of the scene and the arrays of the frames
(ours and the references'), returning one line or None. Rules only speak
when some gate failed, and each checks the bug's own signature, not just
"something is off":

| rule | signature |
|---|---|
| camera mapping | ours' hit points, projected through the contract's camera, land at (c + ½ + a, r + ½ + b) + s·(x − centre): a constant a, b → half-pixel shift; s = −2 on one axis → mirrored; s ≠ 0 → zoom |
| Z unnormalised | ours' Z equals \|P − eye\| / \|dir\| instead of \|P − eye\| |
| normals by M⁻¹ | normal errors only on non-uniformly scaled objects, and ours' normal is M⁻¹Mᵀ times the reference's |
| feelers past the light | our extra shadows all have an occluder beyond the light and none before it |
| shadow-ray offset | shadow mismatches concentrated at grazing light (N·L < 0.05) |
| ambient missing | the reference minus ours equals α·C·ambient·ambient_light |
| float32 arithmetic | POV-Ray position gates fail at the float32 level while the Mitsuba gates pass |
| depth limit | ours minus the reference is a positive multiple of the background colour |

Frames: dicts of (rows, cols) arrays with raycheck's channel names (R, G, B, Z,
P.X.., N.X.., id, lit.K); ``refs["povray"]`` and ``refs["mitsuba"]`` may lack
any channel (a rule that needs it stays silent). A reference's ``lit.K`` is its
shadow verdict from our hit points (1 lit, 0 shadowed).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["RULES", "likely_causes", "project_to_pixels", "reference_frame"]


def reference_frame(ref) -> dict | None:
    """A reference as one frame: a dict passes through; an object with ``frame`` (the oracle's
    Z, P, N, id), ``shaded`` ((rows, cols, 3) render) and ``occluded`` ((rows, cols, L) bool
    shadow verdicts from our hit points), like the pipeline's RefData, is merged into one dict
    with R, G, B and lit.K = 1 - occluded.
    """
    if ref is None or isinstance(ref, dict):
        return ref
    frame = dict(getattr(ref, "frame", None) or {})
    shaded = getattr(ref, "shaded", None)
    if shaded is not None and np.ndim(shaded) == 3:
        frame.update({c: np.asarray(shaded)[..., i] for i, c in enumerate("RGB")})
    occ = getattr(ref, "occluded", None)
    if occ is not None and np.ndim(occ) == 3:
        frame.update({f"lit.{k}": 1.0 - np.asarray(occ)[..., k].astype(float) for k in range(np.shape(occ)[2])})
    return frame or None


def _vec(frame: dict, g: str) -> np.ndarray | None:
    if all(f"{g}.{c}" in frame for c in "XYZ"):
        return np.stack([np.asarray(frame[f"{g}.{c}"], float) for c in "XYZ"], -1)
    return None


def _rgb(frame: dict) -> np.ndarray | None:
    if all(c in frame for c in "RGB"):
        return np.stack([np.asarray(frame[c], float) for c in "RGB"], -1)
    return None


def _hit(frame: dict) -> np.ndarray | None:
    return np.asarray(frame["id"]) >= 0 if "id" in frame else None


def _first_ref(refs: dict, *need: str) -> dict | None:
    for name in ("povray", "mitsuba"):
        f = refs.get(name)
        if f is not None and all(k in f for k in need):
            return f
    return None


def project_to_pixels(scene, p: np.ndarray) -> np.ndarray:
    """Continuous image coordinates (..., 2) = (col, row) of world points p (..., 3) through the contract's camera.

    The inverse of the pixel mapping: a pixel-centre ray's hit projects to (c + ½, r + ½).
    """
    cam = scene.camera
    u, v, n = cam.frame()
    nc, nr = cam.resolution
    d = p - np.asarray(cam.eye, float)
    depth = -(d @ n)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = (d @ u) / depth * cam.distance / cam.half_width
        y = (d @ v) / depth * cam.distance / cam.half_height
    return np.stack([(x + 1.0) * nc / 2.0, (1.0 - y) * nr / 2.0], -1)


# ---- the rules ----------------------------------------------------------------------------


def rule_camera(scene, ours, refs, failed) -> str | None:
    """Half-pixel shift, mirrored image, or zoom: fitted from where ours' hit points project."""
    p, hit = _vec(ours, "P"), _hit(ours)
    if p is None or hit is None or hit.sum() < 20:
        return None
    nc, nr = scene.camera.resolution
    rows, cols = np.nonzero(hit)
    proj = project_to_pixels(scene, p[rows, cols])
    ok = np.all(np.isfinite(proj), -1)
    if ok.sum() < 20:
        return None
    centre = np.stack([cols + 0.5, rows + 0.5], -1)[ok]
    off = proj[ok] - centre
    x = centre - np.array([nc / 2.0, nr / 2.0])
    fits = []
    for axis in range(2):
        a = np.stack([np.ones(len(x)), x[:, axis]], -1)
        coef, *_ = np.linalg.lstsq(a, off[:, axis], rcond=None)
        resid = off[:, axis] - a @ coef
        fits.append((coef[0], coef[1], float(np.sqrt(np.mean(resid ** 2)))))
    (ax, sx, rx), (ay, sy, ry) = fits
    if max(rx, ry) > 0.05:
        return None  # not an affine pattern: some other cause
    if abs(sy + 2.0) < 0.02 or abs(sx + 2.0) < 0.02:
        which = "rows (top and bottom)" if abs(sy + 2.0) < 0.02 else "columns (left and right)"
        return (f"row order or handedness: the image is mirrored, {which} swapped "
                "(row 0 is the top; u = normalize(up x n) points right)")
    if max(abs(sx), abs(sy)) > 2e-3:
        return (f"field of view or W/H convention: the image is scaled by {1 + sx:.4g} horizontally and "
                f"{1 + sy:.4g} vertically about its centre (W = distance*tan(fov/2) is the half WIDTH; "
                "H = W*N_R/N_C)")
    if max(abs(ax), abs(ay)) > 0.05:
        return (f"pixel centres or half-pixel shift: hit points sit {ax:+.3g} columns and {ay:+.3g} rows from the "
                "pixel centres (c + 1/2, r + 1/2)")
    return None


def rule_z_unnormalised(scene, ours, refs, failed) -> str | None:
    """Z equal to the distance divided by the pixel direction's length."""
    p, hit = _vec(ours, "P"), _hit(ours)
    if p is None or hit is None or "Z" not in ours or not hit.any():
        return None
    from raycheck.tracer import primary_rays

    _, d = primary_rays(scene)
    dl = np.linalg.norm(d, axis=1).reshape(hit.shape)
    z = np.asarray(ours["Z"], float)
    ref = _first_ref(refs, "Z")
    dist = np.asarray(ref["Z"], float) if ref is not None else np.linalg.norm(p - np.asarray(scene.camera.eye), axis=-1)
    both = hit & np.isfinite(z) & np.isfinite(dist) & (dist > 0)
    if both.sum() < 10 or np.all(np.abs(dl[both] - 1.0) < 1e-3):
        return None
    rel_true = np.median(np.abs(z[both] - dist[both]) / dist[both])
    rel_bug = np.median(np.abs(z[both] * dl[both] - dist[both]) / dist[both])
    if rel_true > 1e-4 and rel_bug < 1e-4:
        return ("Z along the unnormalised ray: Z is t of dir = u_c*u + v_r*v - N*n; write the distance "
                "t*|dir| = |P - eye|")
    return None


def rule_normals_inverse(scene, ours, refs, failed) -> str | None:
    """Normal errors only on non-uniformly scaled objects, matching M^-1 M^T applied to the true normal."""
    ref = _first_ref(refs, "N.X", "id")
    n_a, hit = _vec(ours, "N"), _hit(ours)
    if ref is None or n_a is None or hit is None:
        return None
    n_b = _vec(ref, "N")
    if n_b is None:
        return None
    same = hit & (np.asarray(ref["id"]) == np.asarray(ours["id"]))
    cos = np.einsum("...i,...i", n_a, n_b)
    bad = same & (cos < np.cos(1e-3))
    if bad.sum() < 5:
        return None
    ids = np.asarray(ours["id"])
    matched = 0
    for j in np.unique(ids[bad]):
        node = scene.objects[int(j)]
        if node.is_csg and len({id(l) for l in node.leaves()}) > 1:
            leaves = node.leaves()
            if any(not np.allclose(l.world_from_object[:3, :3], leaves[0].world_from_object[:3, :3]) for l in leaves):
                return None  # several transforms under one id: cannot tell which applies
            node = leaves[0]
        a = node.world_from_object[:3, :3]
        sv = np.linalg.svd(a, compute_uv=False)
        if sv[0] / sv[-1] < 1 + 1e-6:
            return None  # an error on a uniformly scaled object: not this bug
        sel = bad & (ids == j)
        pred = n_b[sel] @ (np.linalg.inv(a) @ a.T).T  # n' ~ A^-1 A^T n_true with n_true ~ A^-T n_obj
        pred /= np.linalg.norm(pred, axis=1, keepdims=True)
        matched += int((np.abs(np.einsum("ij,ij->i", pred, n_a[sel])) > np.cos(1e-3)).sum())
    if matched >= 0.9 * bad.sum():
        return ("normals transformed by M^-1 instead of M^-T: normals are wrong only on non-uniformly scaled "
                "objects, exactly as M^-1 would turn them")
    return None


def _lit_pairs(scene, ours, refs):
    ref = _first_ref(refs, *(f"lit.{k}" for k in range(len(scene.lights))))
    if ref is None or not scene.lights or not all(f"lit.{k}" in ours for k in range(len(scene.lights))):
        return None
    return ref


def rule_feelers_past_light(scene, ours, refs, failed) -> str | None:
    """Our extra shadows all have an occluder beyond the light and none between the point and the light.

    "Extra" is judged against a reference's ``lit.K`` where it has one; otherwise the
    segment from the point to the light is traced with raycheck's own intersector.
    """
    n_l = len(scene.lights)
    p, hit = _vec(ours, "P"), _hit(ours)
    if not n_l or p is None or hit is None or not all(f"lit.{k}" in ours for k in range(n_l)):
        return None
    ref = _lit_pairs(scene, ours, refs)
    from raycheck.tracer import intersect_rays

    extra, beyond, before = 0, 0, 0
    for k, light in enumerate(scene.lights):
        mine = hit & (np.asarray(ours[f"lit.{k}"]) < 0.5)
        if ref is not None:
            mine &= np.asarray(ref[f"lit.{k}"]) >= 0.5
        if not mine.any():
            continue
        pts = p[mine]
        q = np.broadcast_to(np.asarray(light.position, float), pts.shape).copy()
        d = q - pts
        # Between the point and the light: from the light backwards, stopping short of the point.
        h = intersect_rays(scene, q, -d)
        clear = ~(h["hit"] & (h["t"] < 1.0 - 1e-6))
        if ref is None:
            pts, q, d = pts[clear], q[clear], d[clear]  # only shadows the segment does not explain
            clear = clear[clear]
        extra += len(pts)
        before += int((~clear).sum())
        # Beyond the light: the same line, from the light onwards (t > 0 from q).
        beyond += int(intersect_rays(scene, q, d)["hit"].sum()) if len(q) else 0
    if extra >= 5 and beyond >= 0.9 * extra and before <= 0.1 * extra:
        return ("shadow feelers not limited to the light distance: the extra shadows have their occluder beyond "
                "the light (accept hits only for 0 < t < 1 along P + (L - P) t)")
    return None


def rule_grazing_offset(scene, ours, refs, failed) -> str | None:
    """Shadow mismatches concentrated where the light grazes the surface."""
    ref = _lit_pairs(scene, ours, refs)
    p, n, hit = _vec(ours, "P"), _vec(ours, "N"), _hit(ours)
    if ref is None or p is None or n is None:
        return None
    eye = np.asarray(scene.camera.eye, float)
    n_face = np.where((np.einsum("...i,...i", n, eye - p) < 0)[..., None], -n, n)
    mism, graze_mism, graze_all, facing_all = 0, 0, 0, 0
    for k, light in enumerate(scene.lights):
        to_l = np.asarray(light.position, float) - p
        nl = np.einsum("...i,...i", n_face, to_l) / np.maximum(np.linalg.norm(to_l, axis=-1), 1e-300)
        facing = hit & (nl > 1e-10)
        diff = facing & ((np.asarray(ours[f"lit.{k}"]) < 0.5) != (np.asarray(ref[f"lit.{k}"]) < 0.5))
        graze = facing & (nl < 0.05)
        mism += int(diff.sum())
        graze_mism += int((diff & graze).sum())
        graze_all += int(graze.sum())
        facing_all += int(facing.sum())
    if mism >= 3 and graze_mism >= 0.9 * mism and graze_all < 0.5 * facing_all:
        return ("shadow-ray offset: shadow mismatches occur only at grazing light (N.L < 0.05), where a hit point "
                "rounded into the surface shadows itself; start feelers off the surface by an error bound")
    return None


def _ambient_map(scene, ids: np.ndarray) -> np.ndarray:
    """(rows, cols, 3) alpha*C*ka*ambient_light per pixel; NaN where an object's leaves' materials differ."""
    table = np.zeros((len(scene.objects) + 1, 3))
    for j, ob in enumerate(scene.objects):
        mats = {id(l.material): l.material for l in ob.leaves()}
        if len(mats) != 1:
            table[j] = np.nan
            continue
        m = next(iter(mats.values()))
        table[j] = (1 - m.transmit) * m.ambient * np.asarray(m.color) * np.asarray(scene.render.ambient_light)
    return table[np.where(ids >= 0, ids, len(scene.objects))]


def rule_ambient_missing(scene, ours, refs, failed) -> str | None:
    """The reference minus ours equals the ambient term on the pixels that differ."""
    ref = _first_ref(refs, "R", "G", "B")
    a, hit = _rgb(ours), _hit(ours)
    if ref is None or a is None or hit is None:
        return None
    b = _rgb(ref)
    assert b is not None  # _first_ref chose a frame with R, G and B
    amb = _ambient_map(scene, np.asarray(ours["id"]))
    # Opaque, non-mirror objects only: their colour is their own local light.
    plain = np.array([all(l.material.reflect == 0 and l.material.transmit == 0 for l in ob.leaves())
                      for ob in scene.objects] + [False])
    sel = hit & plain[np.where(np.asarray(ours["id"]) >= 0, ours["id"], len(scene.objects))] & \
        np.all(np.isfinite(amb), -1) & (amb.max(-1) > 1e-3) & (b.max(-1) < 0.999)
    if sel.sum() < 20:
        return None
    diff = b[sel] - a[sel]
    resid = np.abs(diff - amb[sel]).max(-1)
    if np.median(np.abs(diff).max(-1)) > 1e-3 and np.mean(resid < 2e-3) > 0.9:
        return ("ambient term missing: the image is darker by alpha*C*ambient*ambient_light everywhere "
                "(I = alpha*C*ambient*ambient_light + ...)")
    return None


def rule_float32(scene, ours, refs, failed) -> str | None:
    """POV-Ray's position gate fails at float32 level while every Mitsuba gate passes."""
    if not any(f.startswith("positions[povray]") for f in failed):
        return None
    if any(f.endswith("[mitsuba]") and f.split("[")[0] in ("hits", "positions", "normals") for f in failed):
        return None
    ref = refs.get("povray")
    p, hit = _vec(ours, "P"), _hit(ours)
    if ref is None or p is None or _vec(ref, "P") is None:
        return None
    same = hit & (np.asarray(ref["id"]) == np.asarray(ours["id"]))
    if not same.any():
        return None
    err = np.linalg.norm(p - _vec(ref, "P"), axis=-1)[same]
    mag = np.maximum(np.abs(p[same]).max(-1), np.linalg.norm(p[same] - np.asarray(scene.camera.eye), axis=-1))
    rel = float(np.max(err / mag))
    eps32 = float(np.finfo(np.float32).eps)
    if eps32 / 64 < rel < eps32 * 4096:
        return (f"float32 arithmetic: position errors reach {rel / eps32:.3g} float32 ulps while the Mitsuba gates "
                "pass; compute in float64, or declare \"precision\": \"float32\" in the capabilities")
    return None


def rule_depth_background(scene, ours, refs, failed) -> str | None:
    """Ours minus the reference is a positive multiple of the background colour."""
    bg = np.asarray(scene.render.background, float)
    ref = _first_ref(refs, "R", "G", "B")
    a = _rgb(ours)
    if ref is None or a is None or bg.max() <= 0:
        return None
    diff = a - _rgb(ref)
    off = np.abs(diff).max(-1) > 1e-3
    if off.sum() < 3:
        return None
    d = diff[off]
    k = d @ bg / (bg @ bg)
    resid = np.abs(d - k[:, None] * bg).max(-1)
    if np.mean((k > 0) & (resid < 1e-3 + 1e-3 * np.abs(d).max(-1))) > 0.9:
        return ("depth limit returns background, expected black: a ray deeper than max_depth must return "
                "black (POV-Ray's max_trace_level); only misses see the background")
    return None


# name -> rule; evaluated in this order, every match reported.
RULES: dict[str, Callable] = {
    "camera": rule_camera,
    "z_unnormalised": rule_z_unnormalised,
    "normals_inverse": rule_normals_inverse,
    "feelers_past_light": rule_feelers_past_light,
    "grazing_offset": rule_grazing_offset,
    "ambient_missing": rule_ambient_missing,
    "float32": rule_float32,
    "depth_background": rule_depth_background,
}


def likely_causes(scene, ours: dict, refs: dict, failed: list[str]) -> list[str]:
    """One line per rule whose signature the failure shows; [] when no gate failed or nothing matches.

    Parameters
    ----------
    ours : dict of (rows, cols) arrays
        Our (or the external tracer's) frame.
    refs : dict
        ``"povray"`` / ``"mitsuba"`` frames (any subset of the channels), or objects with
        ``frame``, ``shaded`` and ``occluded`` (see :func:`reference_frame`).
    failed : list of str
        Failed gate keys, e.g. ``"positions[povray]"``.
    """
    if not failed:
        return []
    refs = {k: f for k, f in ((k, reference_frame(v)) for k, v in (refs or {}).items()) if f is not None}
    out = []
    for rule in RULES.values():
        try:
            msg = rule(scene, ours, refs, failed)
        except (ValueError, IndexError, KeyError, np.linalg.LinAlgError):
            msg = None  # a rule that cannot read these arrays says nothing
        if msg:
            out.append(msg)
    return out
