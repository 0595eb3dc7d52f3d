"""Fuzzing the loader through the CLI: every input ends in exit 0 or 2, never an internal error.

Scene trees are generated from the JSON Schema that ``raycheck schema`` prints
(so the fuzzer follows the format as it is declared, not as this file remembers
it), then mutated: huge, tiny, NaN, infinite and deep values, wrong types,
unknown keys and odd paths. Each document is written as YAML or JSON and run
through ``raycheck render`` (``main()``) at 4x4 pixels: a valid scene renders
(exit 0, nothing on stderr), an invalid one is one line with exit 2.

Examples: 200 by default (CI); the slow mode is ``RAYCHECK_FUZZ_EXAMPLES=2000``.
The seed corpus (tests/fuzz/corpus) holds the hostile cases of issue 12 as files.
"""

from __future__ import annotations

import json
import math
import os
import string
import warnings
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from raycheck.cli import main

CORPUS = Path(__file__).resolve().parent / "corpus"
EXAMPLES = int(os.environ.get("RAYCHECK_FUZZ_EXAMPLES", "200"))


def _schema() -> dict:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["schema"]) == 0
    return json.loads(buf.getvalue())


SCHEMA = _schema()
DEFS = SCHEMA["$defs"]
ODD_PATHS = ["mesh.ply", "mesh.obj", "../outside.ply", "a\0b.ply", "/dev/zero", "zero.ply", "loop.ply",
             "fifo.ply", "folder", "nothere.obj", "x" * 5000, "mesh.stl", "", "."]


# ---- strategies from the JSON Schema ------------------------------------------------------


def from_schema(s: dict, depth: int = 0, key: str = "") -> st.SearchStrategy:
    """Values valid under schema ``s`` (bounded so that a valid scene renders quickly)."""
    if "$ref" in s:
        name = s["$ref"].rsplit("/", 1)[-1]
        if depth > 2:  # stop the recursion of CSG: leaves only
            return st.just({"shape": "sphere"})
        return st.deferred(lambda: from_schema(DEFS[name], depth + 1, key))
    if "const" in s:
        return st.just(s["const"])
    if "enum" in s:
        return st.sampled_from(s["enum"])
    if "oneOf" in s and "properties" not in s:
        return st.one_of([from_schema(x, depth, key) for x in s["oneOf"]])
    t = s.get("type")
    if t == "object":
        props = s.get("properties", {})
        if "oneOf" in s:  # exactly one of these keys (transform steps)
            return st.one_of([st.fixed_dictionaries({k: from_schema(props[k], depth, k)})
                              for alt in s["oneOf"] for k in alt["required"]])
        if props:
            req = set(s.get("required", []))
            return st.fixed_dictionaries(
                {k: from_schema(v, depth, k) for k, v in props.items() if k in req},
                optional={k: from_schema(v, depth, k) for k, v in props.items() if k not in req})
        extra = s.get("additionalProperties")
        if isinstance(extra, dict):
            return st.dictionaries(st.text(string.ascii_lowercase, min_size=1, max_size=6),
                                   from_schema(extra, depth, key), max_size=3)
        return st.just({})
    if t == "array":
        lo = s.get("minItems", 0)
        hi = min(s.get("maxItems", lo + 3), lo + 3)
        return st.lists(from_schema(s["items"], depth, key), min_size=lo, max_size=hi)
    if t in ("number", "integer"):
        lo = s.get("minimum", s.get("exclusiveMinimum", -10))
        hi = s.get("maximum", s.get("exclusiveMaximum", 10))
        hi = min(hi, lo + 20)
        if t == "integer":
            if key in ("resolution", "samples"):
                hi = min(hi, lo + 3)
            return st.integers(int(math.ceil(lo)) + ("exclusiveMinimum" in s), int(hi))
        return st.floats(lo, hi, exclude_min="exclusiveMinimum" in s, exclude_max="exclusiveMaximum" in s,
                         allow_nan=False)
    if t == "string":
        if key == "file":
            return st.sampled_from(ODD_PATHS)
        return st.text(min_size=0, max_size=min(s.get("maxLength", 12), 12))
    if t == "boolean":
        return st.booleans()
    return st.none()


def _fixup(doc: dict) -> dict:
    """Make a generated tree valid where the schema alone cannot say so (before mutating)."""
    cam = doc.get("camera")
    if isinstance(cam, dict):
        cam["resolution"] = [4, 4]
        if "fov" in cam:
            cam.pop("half_width", None)
            cam.pop("half_height", None)
        else:
            cam.setdefault("half_width", 0.5)
            cam.setdefault("half_height", 0.5)
        if cam.get("eye") == cam.get("look_at"):
            cam["eye"] = [0.0, 0.0, 5.0]
            cam["look_at"] = [0.0, 0.0, 0.0]
    render = doc.setdefault("render", {})
    render["samples"] = 1
    mats = doc.setdefault("materials", {})

    def walk(o):
        if isinstance(o, dict):
            if isinstance(o.get("material"), str):
                mats.setdefault(o["material"] or "m", {})
                o["material"] = o["material"] or "m"
            for c in o.get("children", []):
                walk(c)
    for o in doc.get("objects", []):
        walk(o)
    return doc


def _deep(n: int, kind: str):
    v: object = 1
    for _ in range(n):
        v = [v] if kind == "list" else {"a": v}
    return v


HOSTILE = st.sampled_from([
    1e300, -1e300, 10**400, -(10**400), 5e-324, 1e-300, float("nan"), float("inf"), float("-inf"), 0, -1,
    2**63, 1.5, "", "x" * 300, "\0", "../../etc/passwd", None, True, [], {}, [1, 2], {"shape": "sphere"},
    _deep(300, "list"), _deep(300, "dict"), "1e5", 1e39,
])


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _mutate(doc, data):
    paths = list(_paths(doc))[1:]
    for _ in range(data.draw(st.integers(0, 3), label="mutations")):
        if not paths:
            break
        path = data.draw(st.sampled_from(paths), label="path")
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            last = path[-1]
            what = data.draw(st.sampled_from(["replace", "replace", "delete", "typo", "grow"]), label="op")
            if what == "replace":
                parent[last] = data.draw(HOSTILE, label="value")
            elif what == "delete":
                del parent[last]
            elif what == "typo" and isinstance(parent, dict):
                parent[str(last)[:-1] + "x"] = parent.pop(last)
            elif what == "grow" and isinstance(parent[last], list):
                parent[last] = parent[last] * data.draw(st.integers(2, 50), label="times")
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed the place
    return doc


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    (d / "mesh.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
                                "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    (d / "mesh.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (d / "zero.ply").symlink_to("/dev/zero")
    (d / "loop.ply").symlink_to("loop.ply")
    os.mkfifo(d / "fifo.ply")
    (d / "folder").mkdir()
    (d.parent / "outside.ply").write_text("ply\n")
    return d


def _run(argv, capsys):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status = main(argv)
    err = capsys.readouterr().err
    return status, err, [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)]


def _check(status, err, warned, label):
    assert status in (0, 2), f"{label}: exit {status}: {err}"
    assert "internal error" not in err and "Traceback" not in err, f"{label}: {err}"
    if status == 2:
        assert len(err.strip().splitlines()) == 1, f"{label}: {err}"
    else:
        assert err.strip() == "", f"{label}: {err}"
    assert not warned, f"{label}: warnings {warned}"


@settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=EXAMPLES <= 200,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                 HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much])
@given(doc=from_schema(SCHEMA), data=st.data(), as_json=st.booleans())
def test_fuzzed_scenes_exit_0_or_2(doc, data, as_json, folder, capsys):
    doc = _fixup(doc)  # valid, and a tiny render
    if data.draw(st.integers(0, 3), label="mutate?"):  # one in four stays valid
        doc = _mutate(doc, data)
    path = folder / ("scene.json" if as_json else "scene.yaml")
    try:
        path.write_text(json.dumps(doc) if as_json else yaml.safe_dump(doc))
    except (ValueError, RecursionError, yaml.YAMLError):
        return  # not writable in this format (e.g. a NUL in YAML text); nothing to load
    out = folder / "out.png"
    out.unlink(missing_ok=True)
    status, err, warned = _run(["render", str(path), "-o", str(out), "-q"], capsys)
    _check(status, err, warned, path.read_text()[:2000])
    if status == 2:
        assert not out.exists()
    out.unlink(missing_ok=True)


@pytest.mark.parametrize("case", sorted(p.name for p in CORPUS.iterdir() if p.suffix in (".yaml", ".json")))
def test_seed_corpus_exits_0_or_2(case, tmp_path, capsys):
    for f in CORPUS.iterdir():
        (tmp_path / f.name).write_bytes(f.read_bytes())
    status, err, warned = _run(["render", str(tmp_path / case), "-o", str(tmp_path / "o.exr"), "-q"], capsys)
    _check(status, err, warned, case)
    assert status == (0 if case in ("good.yaml", "yaml12_float_spellings.yaml") else 2), err
