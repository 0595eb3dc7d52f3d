"""The scene format: JSON Schema, validator and reference page agree."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
import yaml

from raycheck.cli import main
from raycheck.tracer.spec import markdown_reference

ROOT = Path(__file__).resolve().parents[1]


def _schema(capsys):
    assert main(["schema"]) == 0
    return json.loads(capsys.readouterr().out)


def test_schema_accepts_the_shipped_scenes(capsys):
    schema = _schema(capsys)
    jsonschema.Draft202012Validator.check_schema(schema)
    files = sorted(ROOT.glob("scenes/*.yaml")) + sorted(ROOT.glob("reports/suites/**/*.yaml"))
    assert files
    for f in files:
        jsonschema.validate(yaml.safe_load(f.read_text()), schema)


@pytest.mark.parametrize("bad", [
    {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}, "objects": [{"shape": "sphere", "radius": 2}]},
    {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0], "zoom": 2}, "objects": []},
    {"camera": {"eye": [0, 0, 1], "look_at": [0, 0, 0]}, "objects": [{"shape": "union", "children": []}]},
])
def test_schema_rejects_what_the_loader_rejects(bad, capsys):
    schema = _schema(capsys)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)
    from raycheck.tracer import SceneError, scene_from_dict

    with pytest.raises(SceneError):
        scene_from_dict(bad)


def test_reference_page_is_generated_from_the_spec():
    page = (ROOT / "docs" / "scene-format.md").read_text()
    assert page.strip() == markdown_reference().strip(), "run: raycheck schema --markdown > docs/scene-format.md"


def test_gates_page_is_generated_from_the_gate_table():
    from raycheck.reports.gates import gates_markdown

    page = (ROOT / "docs" / "gates.md").read_text()
    assert page.strip() == gates_markdown().strip(), "run: make docs"
