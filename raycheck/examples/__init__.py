"""Example scenes shipped with raycheck (package data), so the README's commands work after ``pip install``.

``raycheck examples`` lists them, ``raycheck examples NAME`` prints one, and every
scene-taking command accepts ``--example NAME`` in place of a scene file.
"""

from __future__ import annotations

from pathlib import Path

from raycheck.tracer.errors import UsageError

__all__ = ["EXAMPLES_DIR", "examples", "example_path"]

EXAMPLES_DIR = Path(__file__).resolve().parent


def examples() -> dict[str, str]:
    """Name -> one-line description (the scene's ``suite.description``, else its first comment line)."""
    import yaml

    out = {}
    for p in sorted(EXAMPLES_DIR.glob("*.yaml")):
        text = p.read_text(encoding="utf-8")
        doc = yaml.safe_load(text) or {}
        desc = ((doc.get("suite") or {}).get("description") if isinstance(doc, dict) else None) or next(
            (ln.lstrip("# ").strip() for ln in text.splitlines() if ln.startswith("#")), "")
        out[p.stem] = desc
    return out


def example_path(name: str) -> Path:
    """The file of one example; an unknown name is a UsageError that lists the known ones."""
    p = EXAMPLES_DIR / f"{name}.yaml"
    if not p.is_file() or "/" in name:
        raise UsageError(f"--example {name!r}: no such example; expected one of {', '.join(examples())}")
    return p
