"""A/B of two tracers (``--ab A=CMD B=CMD``): where they disagree, even where both pass.

Per scene, two lists:

- ``gates``: every gate (name and reference) whose status differs between A and B;
- ``pixels``: per channel group, how many pixels of A's and B's frames differ by
  more than the tolerance of the gate that reads that channel (POV-Ray,
  float64): ``id`` any difference; ``P`` more than ``positions``' 1e-9 of the
  scene size; ``Z`` more than ``depth``'s 1e-9 of the scene size; ``N`` more
  than ``normals``' 1e-6 rad; ``RGB`` more than ``shading``'s 2/65535 in a
  channel; ``lit`` more than ``shadows``' 0.001. Positions, depths and normals
  are compared where both hit the same object. ``where`` gives up to 8
  ``[row, col]`` of the first differing pixels (row 0 at the top).

The frames are the ones the run judged (kept as ``REPORT/frames/NAME/SCENE.npz``
or in a temporary folder), so the A/B view costs no extra tracer run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["compare_frames", "ab_view", "TOLERANCES"]

#: channel group -> (gate whose tolerance applies, tolerance)
TOLERANCES = {"id": ("objects", 0.0), "P": ("positions", 1e-9), "Z": ("depth", 1e-9), "N": ("normals", 1e-6),
              "RGB": ("shading", 2.0 / 65535.0), "lit": ("shadows", 1e-3)}


def _stack(frame: dict, names) -> np.ndarray | None:
    if not all(n in frame for n in names):
        return None
    return np.stack([np.asarray(frame[n], float) for n in names], -1)


def compare_frames(a: dict, b: dict, *, size: float = 1.0) -> dict:
    """``{group: {"pixels": n, "where": [[row, col], ...], "gate": name, "tolerance": t}}`` of differing pixels.

    ``a`` and ``b`` are frames (channel -> (rows, cols) array); ``size`` the scene's length scale.
    """
    out = {}
    ida, idb = a.get("id"), b.get("id")
    same_hit = None
    if ida is not None and idb is not None and np.shape(ida) == np.shape(idb):
        ida, idb = np.asarray(ida), np.asarray(idb)
        same_hit = (ida == idb) & (ida >= 0)
        masks = {"id": ida != idb}
    else:
        masks = {}
    pa, pb = _stack(a, ["P.X", "P.Y", "P.Z"]), _stack(b, ["P.X", "P.Y", "P.Z"])
    if pa is not None and pb is not None and same_hit is not None and pa.shape == pb.shape:
        masks["P"] = same_hit & (np.linalg.norm(pa - pb, axis=-1) > TOLERANCES["P"][1] * size)
    if "Z" in a and "Z" in b and same_hit is not None and np.shape(a["Z"]) == np.shape(b["Z"]):
        za, zb = np.asarray(a["Z"], float), np.asarray(b["Z"], float)
        with np.errstate(invalid="ignore"):
            masks["Z"] = same_hit & (np.abs(za - zb) > TOLERANCES["Z"][1] * size)
    na, nb = _stack(a, ["N.X", "N.Y", "N.Z"]), _stack(b, ["N.X", "N.Y", "N.Z"])
    if na is not None and nb is not None and same_hit is not None and na.shape == nb.shape:
        cos = np.clip(np.sum(na * nb, -1) / np.maximum(np.linalg.norm(na, axis=-1) * np.linalg.norm(nb, axis=-1),
                                                        1e-300), -1, 1)
        masks["N"] = same_hit & (np.arccos(cos) > TOLERANCES["N"][1])
    ca, cb = _stack(a, ["R", "G", "B"]), _stack(b, ["R", "G", "B"])
    if ca is not None and cb is not None and ca.shape == cb.shape:
        masks["RGB"] = np.any(np.abs(ca - cb) > TOLERANCES["RGB"][1], -1)
    la = sorted(k for k in a if k.startswith("lit."))
    if la and la == sorted(k for k in b if k.startswith("lit.")):
        d = np.max(np.stack([np.abs(np.asarray(a[k], float) - np.asarray(b[k], float)) for k in la], -1), -1)
        masks["lit"] = d > TOLERANCES["lit"][1]
    for group, m in masks.items():
        where = np.argwhere(m)[:8].tolist()
        out[group] = {"pixels": int(np.count_nonzero(m)), "where": where, "gate": TOLERANCES[group][0],
                      "tolerance": TOLERANCES[group][1]}
    return out


def _gates(rec_a: dict, rec_b: dict) -> list[dict]:
    ga = {(g["name"], g.get("reference", "")): g.get("status") for g in rec_a.get("gates", [])}
    gb = {(g["name"], g.get("reference", "")): g.get("status") for g in rec_b.get("gates", [])}
    return [{"gate": n, "reference": r, "a": ga.get((n, r)), "b": gb.get((n, r))}
            for (n, r) in sorted(set(ga) | set(gb)) if ga.get((n, r)) != gb.get((n, r))]


def ab_view(names: tuple[str, str], records: dict, frames_dir: Path) -> dict:
    """The A/B record: ``{"a": NAME, "b": NAME, "scenes": {SCENE: {"verdicts", "gates", "pixels"}}}``."""
    from raycheck.tracer import load_scene

    from ..pipeline.compare import scene_size

    a, b = names
    by_b = {s["name"]: s for s in records[b]["scenes"]}
    scenes = {}
    for sa in records[a]["scenes"]:
        sb = by_b.get(sa["name"])
        if sb is None:
            continue
        entry = {"verdicts": [sa["verdict"], sb["verdict"]], "gates": _gates(sa, sb), "pixels": {}}
        fa, fb = frames_dir / a / f"{sa['name']}.npz", frames_dir / b / f"{sa['name']}.npz"
        if fa.is_file() and fb.is_file():
            try:
                size = scene_size(load_scene(sa["file"]))
            except Exception:  # the scene no longer loads: compare positions in absolute units
                size = 1.0
            with np.load(fa) as za, np.load(fb) as zb:
                entry["pixels"] = compare_frames(dict(za), dict(zb), size=size)
        scenes[sa["name"]] = entry
    return {"a": a, "b": b, "scenes": scenes}


def lines(view: dict) -> list[str]:
    """One line per scene where A and B differ (gates or pixels)."""
    out = []
    for name, e in view["scenes"].items():
        gates = ", ".join(f"{g['gate']}[{g['reference']}] {g['a']}/{g['b']}" for g in e["gates"])
        px = ", ".join(f"{k} {v['pixels']}" for k, v in e["pixels"].items() if v["pixels"])
        if gates or px:
            out.append(f"A/B {name} ({view['a']} {e['verdicts'][0]}, {view['b']} {e['verdicts'][1]}): "
                       f"gates differ: {gates or 'none'}; pixels beyond the gates' tolerances: {px or 'none'}")
    return out
