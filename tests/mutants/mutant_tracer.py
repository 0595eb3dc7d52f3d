#!/usr/bin/env python3
"""raycheck's own tracer with one classic bug planted: the mutation matrix's external tracer.

    python mutant_tracer.py BUG SCENE -o OUT        # OUT ends in .exr or .npyd
    python mutant_tracer.py --list                  # the bugs, one a line
    python mutant_tracer.py conventions:highlight=blinn,ambient=absent SCENE -o OUT

``BUG`` is one of :data:`MUTANTS` or ``none`` (the honest wrapper). A bug is
planted in one of three ways, each as small as the bug itself:

- *source*: one line of a tracer function is replaced (the function is
  recompiled from its own source with the edit; the edit must match, so a
  refactor of the tracer breaks the mutant loudly instead of silently);
- *scene*: the scene model the tracer sees is changed (a camera convention);
- *frame*: the written channels are changed (AOV conventions);
- *convention*: the tracer shades with other shading conventions
  (``raycheck.tracer.shading.Conventions``: the switches of the one shading
  function), and its output is encoded as they say. ``conventions:K=V,...``
  plants any combination (tests/test_reshade.py plants pairs this way).

The references always see the scene file itself (it is run through
``raycheck suite --tracer``), exactly as an external tracer would be.
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import textwrap

# The bugs are planted in the tracer's Python code: keep the numpy backend, which runs it
# (a compiled backend, where there is one, would bypass the patched functions).
os.environ.setdefault("RAYCHECK_BACKEND", "numpy")

import numpy as np  # noqa: E402

from raycheck.tracer import csg, load_scene, primary_rays, render, shading  # noqa: E402
from raycheck.tracer import transforms as tf  # noqa: E402
from raycheck.tracer.imageio import write_image, write_npyd  # noqa: E402

DRY_RUN = False  # set by --check
PLANT_FAILED = 97  # exit status when a bug cannot be planted: never to be mistaken for a caught bug


def patch_source(owner, name: str, old: str, new: str) -> None:
    """Replace ``old`` by ``new`` in the source of ``owner.name`` (a function or method) and rebind it."""
    func = getattr(owner, name)
    src = textwrap.dedent(inspect.getsource(func))
    if old not in src:
        print(f"mutant: {owner.__name__}.{name} no longer contains {old!r}; update the mutant", file=sys.stderr)
        raise SystemExit(PLANT_FAILED)
    if DRY_RUN:
        return  # --check: the edit applies; nothing is rebound
    # Lines after the first of a multi-line edit get the indentation of the line edited.
    line = next(l for l in src.splitlines() if old.splitlines()[0] in l)
    indent = line[: len(line) - len(line.lstrip())]
    new = new.replace("\n", "\n" + indent)
    module = sys.modules[func.__module__]
    ns = dict(module.__dict__)
    exec(compile(src.replace(old, new), f"<mutant {func.__module__}.{name}>", "exec"), ns)
    setattr(owner, name, ns[name])


# ---- the bugs --------------------------------------------------------------------------------
# name -> (kind, one-line description). Planting is in plant() / mutate_scene() / mutate_frame().

MUTANTS = {
    "camera_fov_vertical": ("scene", "fov taken as the vertical field of view (H = N tan(fov/2), W = H N_C/N_R)"),
    "pixel_corners": ("source", "rays through pixel corners (c, r) instead of centres (c + 1/2, r + 1/2)"),
    "normals_inverse": ("source", "normals transformed by M^-1 instead of M^-T"),
    "csg_difference_normals": ("source", "a subtracted operand's normal is not reversed"),
    "blinn": ("source", "Blinn-Phong half-vector highlight instead of Phong's R.L"),
    "shadow_acne": ("source", "shadow feelers start exactly at the hit point (no offset)"),
    "feelers_past_light": ("source", "shadow feelers count occluders beyond the light"),
    "falloff_ignored": ("source", "inverse-square falloff ignored"),
    "ior_inverted": ("source", "refraction with the inverse ior (eta = ior entering)"),
    "tir_ignored": ("source", "total internal reflection adds nothing (the mirror ray is dropped)"),
    "lit_from_1": ("frame", "lit.K numbered from 1"),
    "z_unnormalised": ("frame", "Z written as t along the unnormalised pixel direction"),
    "rows_flipped": ("frame", "row 0 written at the bottom (every channel mirrored vertically)"),
    "ambient_missing": ("source", "the ambient term is left out"),
    "depth_background": ("source", "a path deeper than max_depth returns the background, not black"),
    # Shading conventions (tracer.shading.Conventions), named by reports/diagnosis/reshade.py.
    "blinn_exponent4": ("convention", "Blinn-Phong highlight with 4x the exponent (the usual Phong look-alike)"),
    "exponent_doubled": ("convention", "Phong highlight with twice the exponent"),
    "ambient_uncoloured": ("convention", "ambient not multiplied by the colour"),
    "ambient_absent_in_shadow": ("convention", "ambient left out where no light reaches the point"),
    "local_unweighted": ("convention", "ambient and diffuse not weighted by (1 - transmit)"),
    "highlight_weighted": ("convention", "the highlight weighted by (1 - transmit)"),
    "weights_swapped": ("convention", "reflected ray weighted by transmit, refracted ray by reflect"),
    "conserve_energy": ("convention", "refracted ray weighted by transmit*(1 - reflect)"),
    "fresnel": ("convention", "reflection by Schlick's Fresnel curve instead of the constant reflect"),
    "tir_filtered": ("convention", "the total-internal-reflection ray multiplied by transmit"),
    "srgb_output": ("convention", "sRGB-encoded output instead of linear"),
    "gamma22_output": ("convention", "gamma 2.2-encoded output instead of linear"),
}
# bug -> (the diagnosis that names it, the rule's or the alternative's name, the scene that shows it, the test that
# asserts it). docs/mutation-matrix.md's second table (tests/mutants/matrix.py). Re-shading names an
# ALTERNATIVES key of reports/diagnosis/reshade.py; a rule is a RULES key of reports/diagnosis/rules.py.
NAMED_BY = {
    "camera_fov_vertical": ("rule", "camera", "09_shadow", "test_diagnosis"),
    "pixel_corners": ("rule", "camera", "09_shadow", "test_diagnosis, test_mutations"),
    "rows_flipped": ("rule", "camera", "09_shadow", "test_diagnosis, test_mutations"),
    "z_unnormalised": ("rule", "z_unnormalised", "02_sphere", "test_diagnosis, test_mutations"),
    "normals_inverse": ("rule", "normals_inverse", "24_shear_matrix", "test_diagnosis"),
    "feelers_past_light": ("rule", "feelers_past_light", "a light under a ball", "test_diagnosis"),
    "depth_background": ("rule", "depth_background", "two mirrors", "test_diagnosis, test_mutations"),
    "ambient_missing": ("rule + re-shading", "ambient_missing; ambient_absent", "09_shadow",
                        "test_diagnosis, test_reshade"),
    "blinn": ("re-shading", "blinn", "02_sphere", "test_reshade"),
    "blinn_exponent4": ("re-shading", "blinn (exponent fitted: 4)", "09_shadow", "test_reshade"),
    "exponent_doubled": ("re-shading", "exponent (fitted: 2)", "02_sphere", "test_reshade"),
    "ambient_uncoloured": ("re-shading", "ambient_uncoloured", "09_shadow", "test_reshade"),
    "ambient_absent_in_shadow": ("re-shading", "ambient_absent_in_shadow", "09_shadow", "test_reshade"),
    "local_unweighted": ("re-shading", "local_unweighted", "16_filtered_shadows", "test_reshade"),
    "highlight_weighted": ("re-shading", "highlight_weighted", "32_refraction_lens", "test_reshade"),
    "weights_swapped": ("re-shading", "weights_swapped", "14_glass_sphere", "test_reshade"),
    "conserve_energy": ("re-shading", "conserve_energy", "a reflecting glass ball", "test_reshade"),
    "fresnel": ("re-shading", "fresnel", "36_depth_limit_mirrors", "test_reshade"),
    "tir_ignored": ("re-shading", "tir_dropped", "15_glass_tir", "test_reshade"),
    "tir_filtered": ("re-shading", "tir_filtered", "15_glass_tir", "test_reshade"),
    "ior_inverted": ("re-shading", "ior_inverted", "32_refraction_lens", "test_reshade"),
    "srgb_output": ("re-shading", "srgb", "02_sphere", "test_reshade"),
    "gamma22_output": ("re-shading", "gamma22", "09_shadow", "test_reshade"),
}
CONVENTION_MUTANTS = {
    "blinn_exponent4": {"highlight": "blinn", "exponent_scale": 4.0}, "exponent_doubled": {"exponent_scale": 2.0},
    "ambient_uncoloured": {"ambient": "uncoloured"}, "ambient_absent_in_shadow": {"ambient": "absent_in_shadow"},
    "local_unweighted": {"local_weight": "none"}, "highlight_weighted": {"local_weight": "all"},
    "weights_swapped": {"ray_weights": "swapped"}, "conserve_energy": {"ray_weights": "conserve_energy"},
    "fresnel": {"ray_weights": "fresnel"}, "tir_filtered": {"tir": "filtered"},
    "srgb_output": {"encoding": "srgb"}, "gamma22_output": {"encoding": "gamma22"},
}


def conventions_of(bug: str):
    """The Conventions a *convention* bug plants (``conventions:K=V,...`` or a CONVENTION_MUTANTS name), or None."""
    if bug.startswith("conventions:"):
        changes = {}
        for item in filter(None, bug.split(":", 1)[1].split(",")):
            k, _, v = item.partition("=")
            changes[k] = float(v) if k == "exponent_scale" else v
    elif bug in CONVENTION_MUTANTS:
        changes = CONVENTION_MUTANTS[bug]
    else:
        return None
    try:
        return shading.Conventions(**changes)
    except (TypeError, ValueError) as e:
        print(f"mutant: {bug}: {e}", file=sys.stderr)
        raise SystemExit(PLANT_FAILED) from None


def patch_method(owner, names: tuple, old: str, new: str) -> None:
    """patch_source on the first of ``names`` whose source holds ``old`` (code moves between methods)."""
    for name in names:
        func = getattr(owner, name, None)
        if func is not None and old in textwrap.dedent(inspect.getsource(func)):
            return patch_source(owner, name, old, new)
    return patch_source(owner, names[0], old, new)  # reports the miss and exits PLANT_FAILED


# Where the integrator's local shading (ambient, lights, feelers) lives.
LOCAL = ("_local", "radiance")


def plant(bug: str) -> None:
    """Apply a *source* (or *convention*) bug to the imported tracer."""
    I = shading.Integrator
    conv = conventions_of(bug)
    if conv is not None:
        if not DRY_RUN:
            I.conventions = conv  # the numpy path (RAYCHECK_BACKEND=numpy above) reads it
        return
    if bug == "pixel_corners":
        from raycheck.tracer import scene as scene_mod

        patch_source(scene_mod.Camera, "directions", "u, v, n = self.frame()",
                     "u, v, n = self.frame()\ncols = cols - 0.5\nrows = rows - 0.5")
    elif bug == "normals_inverse":
        patch_source(tf, "transform_normals", "_apply(object_from_world[:3, :3].T, n_obj)",
                     "_apply(object_from_world[:3, :3], n_obj)")
    elif bug == "csg_difference_normals":
        patch_source(csg, "combine", 'sign_b = -b.sign if op == "difference" else b.sign', "sign_b = b.sign")
    elif bug == "blinn":
        patch_method(I, LOCAL, "c = _dot(Dn, Lh)",
                     "hv = Lh - D\nc = _dot(N, hv / np.sqrt(_dot(hv, hv))[:, None])")
    elif bug == "shadow_acne":
        patch_method(I, LOCAL, "origin = spawn_ray(p[j], n_out[j], Lj, delta=delta[j])", "origin = p[j]")
    elif bug == "feelers_past_light":
        patch_source(I, "_transmittance", "t_max = feeler_t_max(eng.dtype)", "t_max = np.inf")
    elif bug == "falloff_ignored":
        patch_method(I, LOCAL, "if inv_sq:", "if False:")
    elif bug == "ior_inverted":
        patch_source(I, "radiance", "eta = np.where(entering, 1.0 / ior[tr], ior[tr])",
                     "eta = np.where(entering, ior[tr], 1.0 / ior[tr])")
    elif bug == "tir_ignored":
        patch_source(I, "radiance", 'I[j] += self.radiance(org, dirs, depth + 1, kind="tir"',
                     'I[j] += 0.0 * self.radiance(org, dirs, depth + 1, kind="tir"')
    elif bug == "ambient_missing":
        patch_method(I, LOCAL, "I = (alpha * ka)[:, None] * C * self.ambient_light",
                     "I = np.zeros((len(idx), 3))")
    elif bug == "depth_background":
        patch_source(I, "radiance", "if depth > self.max_depth:",
                     "if depth > self.max_depth:\n    color[:] = self.background")


def mutate_scene(bug: str, scene, raw: dict):
    if bug == "camera_fov_vertical" and raw.get("camera", {}).get("fov") is not None:
        nc, nr = scene.camera.resolution
        h = scene.camera.half_width  # N tan(fov/2), now taken as the half height
        return scene.with_camera(half_height=h, half_width=h * nc / nr)
    return scene


def mutate_frame(bug: str, scene, frame: dict) -> dict:
    if bug == "lit_from_1":
        lits = {k: v for k, v in frame.items() if k.startswith("lit.")}
        frame = {k: v for k, v in frame.items() if not k.startswith("lit.")}
        frame.update({f"lit.{int(k[4:]) + 1}": v for k, v in lits.items()})
    elif bug == "z_unnormalised":
        _, d = primary_rays(scene)
        dl = np.linalg.norm(d, axis=1).reshape(frame["Z"].shape)
        frame = dict(frame, Z=frame["Z"] / dl)
    elif bug == "rows_flipped":
        frame = {k: np.ascontiguousarray(v[::-1]) for k, v in frame.items()}
    return frame


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bug", nargs="?")
    ap.add_argument("scene", nargs="?")
    ap.add_argument("-o", "--output")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--check", action="store_true", help="plant every bug (each in turn) and exit 0 if all apply")
    ap.add_argument("--plant-only", metavar="BUG", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.list:
        for k, (kind, what) in MUTANTS.items():
            print(f"{k}\t{kind}\t{what}")
        return 0
    if a.check:  # every source edit still applies to today's tracer (checked, not applied)
        global DRY_RUN
        DRY_RUN = True
        for k in MUTANTS:
            plant(k)
        return 0
    if a.plant_only:
        plant(a.plant_only)
        return 0
    if a.bug != "none" and a.bug not in MUTANTS and conventions_of(a.bug) is None:
        ap.error(f"unknown bug {a.bug!r}; see --list")
    if not (a.scene and a.output):
        ap.error("give BUG SCENE -o OUT")
    import yaml

    with open(a.scene) as f:
        raw = yaml.safe_load(f) if not a.scene.endswith(".json") else __import__("json").load(f)
    if a.bug != "none":
        plant(a.bug)
    scene = load_scene(a.scene)
    frame = render(mutate_scene(a.bug, scene, raw), aovs="all")
    frame = mutate_frame(a.bug, scene, frame)
    conv = conventions_of(a.bug) if a.bug != "none" else None
    if conv is not None and conv.encoding != "linear":
        rgb = shading.encode(np.stack([frame[c] for c in "RGB"], -1), conv.encoding)
        frame.update({c: rgb[..., i] for i, c in enumerate("RGB")})
    if a.output.endswith(".npyd"):
        if a.bug == "lit_from_1":  # a 1-based C array: slot 0 unused
            frame["lit.0"] = np.zeros_like(frame["R"])
        write_npyd(a.output, frame)
    else:
        write_image(a.output, frame)
    return 0


if __name__ == "__main__":
    sys.exit(main())
