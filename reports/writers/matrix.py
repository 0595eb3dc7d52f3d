"""The tracer x feature matrix of a multi-tracer run: ``matrix.json``, ``matrix.csv`` and the opening page.

Features of a scene (:func:`scene_features`), derived from the scene itself:
each shape (``shape:sphere``, ``shape:mesh``...; a CSG operation is a shape:
``shape:difference``), the contract's features (``shadows``, ``reflection``,
``refraction``, ``filtered_shadows``, ``falloff``), ``non_square_pixels`` (the
window's aspect differs from the resolution's), ``supersampling``
(``render.samples`` > 1), ``depth_limit`` (``render.max_depth`` below the
default 5), ``multiple_lights`` (two or more), ``nested_csg`` (a CSG operand
that is itself CSG), ``shear`` (a transform whose linear part is not a
rotation times a scale along its own axes: its columns are not orthogonal) and
``extents_off`` (``render.extents`` false). Added to these, the features the
scene file declares in ``suite.features``, which cannot be derived (``tir``,
``occluder_beyond_light``...; the list is ``raycheck.tracer.spec.DECLARED_FEATURES``).

A cell (tracer, feature) counts the tracer's verdicts over the scenes that
exercise the feature. ``fraction`` = passed / judged, where judged leaves out
NOT SUPPORTED scenes; a cell whose scenes are all NOT SUPPORTED has
``fraction`` null and ``status`` ``not_supported``. ``failing`` lists
``SCENE: gate[reference]`` (or ``SCENE: ERROR``) for each scene that is not
PASS or NOT SUPPORTED.

``matrix.json``::

    {"format": 1, "tracers": [NAME...], "features": [FEATURE...],
     "scenes": {SCENE: [FEATURE...]},
     "cells": {NAME: {FEATURE: {"scenes": n, "passed": n, "failed": n, "not_supported": n,
                                "other": n, "fraction": f|null, "status": "pass|fail|partial|not_supported",
                                "failing": ["SCENE: gate[ref]", ...], "anchor": "s3-09_shadow"}}}}

``anchor``: the id of the first failing scene's section on the tracer's page (``""`` when none fails).

``matrix.csv``: one row per cell, columns ``tracer, feature, scenes, passed,
failed, not_supported, other, fraction, status, failing`` (failing joined by ``; ``).
"""

from __future__ import annotations

import csv
import html
import io
import json
from pathlib import Path
from typing import Any

from .html_common import _slug

__all__ = ["scene_features", "matrix", "write_matrix", "CSV_COLUMNS"]

CSV_COLUMNS = ("tracer", "feature", "scenes", "passed", "failed", "not_supported", "other", "fraction", "status",
               "failing")


def scene_features(scene) -> list[str]:
    """The features one loaded scene exercises (see the module docstring), sorted."""
    from raycheck.reports.pipeline.tracer_contract import scene_features as contract_features

    shapes, feats = contract_features(scene)
    out = {f"shape:{s}" for s in shapes} | set(feats)
    cam = scene.camera
    nc, nr = cam.resolution
    if cam.half_width and cam.half_height and abs(cam.half_width / cam.half_height - nc / nr) > 1e-9:
        out.add("non_square_pixels")
    if getattr(scene.render, "samples", 1) > 1:
        out.add("supersampling")
    if getattr(scene.render, "max_depth", 5) < 5:
        out.add("depth_limit")
    if len(scene.lights) >= 2:
        out.add("multiple_lights")
    if not getattr(scene.render, "extents", True):
        out.add("extents_off")
    nodes = _nodes(scene.objects)
    if any(n.is_csg and any(c.is_csg for c in n.children) for n in nodes):
        out.add("nested_csg")
    if any(_sheared(n.world_from_object) for n in nodes if not n.is_csg):
        out.add("shear")
    out |= set((scene.suite or {}).get("features") or ())
    return sorted(out)


def _nodes(objects) -> list:
    out: list = []
    for o in objects:
        out.append(o)
        out += _nodes(o.children)
    return out


def _sheared(world_from_object) -> bool:
    """The linear part's columns are not mutually orthogonal (a rotation and axis scales keep them so)."""
    import numpy as np

    a = np.asarray(world_from_object, dtype=float)[:3, :3]
    g = a.T @ a
    off = g - np.diag(np.diag(g))
    return bool(np.abs(off).max() > 1e-9 * max(1.0, float(np.abs(g).max())))


def _features_of(rec: dict, cache: dict) -> list[str]:
    f = rec.get("file", "")
    if f not in cache:
        try:
            from raycheck.tracer import load_scene

            cache[f] = scene_features(load_scene(f))
        except Exception:  # a scene that no longer loads has no features to show
            cache[f] = []
    return cache[f]


def _failing(rec: dict) -> list[str]:
    if rec.get("status") == "error" or rec.get("error"):
        return [f"{rec['name']}: ERROR"]
    gates = [f"{rec['name']}: {g['name']}[{g.get('reference', '')}]" for g in rec.get("gates", [])
             if g.get("status") == "fail"]
    return gates or [f"{rec['name']}: {rec.get('verdict', '?')}"]


def matrix(records: dict) -> dict:
    """The matrix of ``{tracer name: results record}`` (the layout in the module docstring)."""
    cache: dict = {}
    scenes: dict = {}
    for rec in records.values():
        for sc in rec["scenes"]:
            scenes.setdefault(sc["name"], _features_of(sc, cache))
    features = sorted({f for fs in scenes.values() for f in fs})
    cells: dict = {}
    for name, rec in records.items():
        row = cells[name] = {}
        for feat in features:
            c: dict[str, Any] = {"scenes": 0, "passed": 0, "failed": 0, "not_supported": 0, "other": 0,
                                 "failing": [], "anchor": ""}
            for i, sc in enumerate(rec["scenes"]):
                if feat not in scenes.get(sc["name"], []):
                    continue
                c["scenes"] += 1
                st = sc.get("status")
                if st == "pass":
                    c["passed"] += 1
                elif st == "not_supported":
                    c["not_supported"] += 1
                else:
                    c["failed" if st == "fail" else "other"] += 1
                    c["failing"] += _failing(sc)
                    c["anchor"] = c["anchor"] or _slug(sc["name"], i)  # the first failing scene on the tracer's page
            judged = c["scenes"] - c["not_supported"]
            c["fraction"] = (c["passed"] / judged) if judged else None
            c["status"] = ("not_supported" if judged == 0 else "pass" if c["passed"] == judged
                           else "fail" if c["passed"] == 0 else "partial")
            row[feat] = c
    return {"format": 1, "tracers": list(records), "features": features, "scenes": scenes, "cells": cells}


def _csv(mat: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for name in mat["tracers"]:
        for feat in mat["features"]:
            c = mat["cells"][name][feat]
            w.writerow([name, feat, c["scenes"], c["passed"], c["failed"], c["not_supported"], c["other"],
                        "" if c["fraction"] is None else f"{c['fraction']:.4f}", c["status"], "; ".join(c["failing"])])
    return buf.getvalue()


def _page(mat: dict, ab_lines=None) -> str:
    e = html.escape
    head = "".join(f"<th>{e(f)}</th>" for f in mat["features"])
    rows = []
    for name in mat["tracers"]:
        cells = []
        for feat in mat["features"]:
            c = mat["cells"][name][feat]
            link = f"tracers/{e(name)}/index.html" + (f"#{e(c['anchor'])}" if c["anchor"] else "")
            if c["status"] == "not_supported":
                text, cls = "NOT SUPPORTED", "ns"
            else:
                text, cls = f"{c['fraction']:.0%} ({c['passed']}/{c['scenes'] - c['not_supported']})", c["status"]
            title = e("\n".join(c["failing"]) or "all pass")
            cells.append(f'<td class="{cls}" title="{title}"><a href="{link}">{text}</a></td>')
        rows.append(f'<tr><th><a href="tracers/{e(name)}/index.html">{e(name)}</a></th>{"".join(cells)}</tr>')
    return ("<!doctype html><meta charset='utf-8'><title>raycheck: tracer x feature matrix</title><style>"
            "body{font-family:sans-serif}td,th{border:1px solid #ccc;padding:3px 6px;text-align:center}"
            ".pass{background:#cfc}.fail{background:#fcc}.partial{background:#ffc}.ns{background:#eee;color:#666}"
            "</style><h1>Tracer x feature</h1><p>Pass fraction of the scenes that exercise each feature "
            "(NOT SUPPORTED scenes left out); a cell links to that tracer's first failing scene, its tooltip lists "
            "the failing gates. Also <a href='matrix.csv'>matrix.csv</a>, <a href='matrix.json'>matrix.json</a>.</p>"
            f"<table><tr><th>tracer</th>{head}</tr>{''.join(rows)}</table>\n"
            + ("" if ab_lines is None else "<h2>A/B</h2><p>Gates whose status differs, and pixels that differ beyond "
               "the gates' tolerances (also <a href='ab.json'>ab.json</a>):</p><ul>"
               + "".join(f"<li>{e(x)}</li>" for x in ab_lines) + ("" if ab_lines else "<li>no difference</li>")
               + "</ul>\n"))


def write_matrix(mat: dict, report_dir, *, ab_lines=None) -> Path:
    """Write ``matrix.json``, ``matrix.csv`` and ``index.html`` (the matrix page) into ``report_dir``."""
    from raycheck.tracer.safeio import write_text

    d = Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    write_text(d / "matrix.json", json.dumps(mat, indent=1))
    write_text(d / "matrix.csv", _csv(mat))
    write_text(d / "index.html", _page(mat, ab_lines))
    return d / "index.html"
