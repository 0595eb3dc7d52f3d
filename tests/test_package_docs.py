"""Pages that must match the code: docs/api.md is current, and every command in the README's
quickstart and in docs/ci.md parses with the real parser (tests/test_wheel.py also runs them)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from raycheck.apidoc import api_markdown
from raycheck.cli import _parser
from raycheck.tracer.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]


def raycheck_lines(text: str) -> list[str]:
    """Every ``raycheck ...`` command in a page: code lines, YAML ``run:``/``- `` items, ``|`` blocks."""
    out = []
    for line in text.splitlines():
        s = re.sub(r"^\s*(-\s+|run:\s*)?(\.venv/bin/)?", "", line).strip()
        if s.startswith("raycheck ") or s == "raycheck":
            out.append(s)
    return out


def quickstart_blocks(readme: str) -> list[str]:
    """The ``sh`` code blocks of the README's Quickstart section, in order."""
    section = readme.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)```", section, re.S)


def quickstart_block(readme: str) -> str:
    return "\n".join(quickstart_blocks(readme))


def argv_of(line: str) -> list[str]:
    words = shlex.split(line, comments=True)
    if ">" in words:
        words = words[:words.index(">")]
    assert words[0] == "raycheck"
    return words[1:]


def test_api_reference_is_current():
    assert (ROOT / "docs" / "api.md").read_text() == api_markdown(), \
        "regenerate it: python -m raycheck.apidoc > docs/api.md"


@pytest.mark.parametrize("page", ["README.md", "docs/ci.md"])
def test_documented_commands_parse(page):
    text = (ROOT / page).read_text()
    # The README: every command of every sh block (the quickstart's are also run, by tests/test_wheel.py).
    lines = raycheck_lines("\n".join(re.findall(r"```sh\n(.*?)```", text, re.S)) if page == "README.md" else text)
    assert len(lines) >= 2, f"{page}: expected raycheck commands"
    parser = _parser()
    for line in lines:
        argv = argv_of(line)
        if argv == ["--version"]:
            continue  # argparse's version action exits; main() is tested for it elsewhere
        try:
            parser.parse_args(argv)
        except UsageError as e:
            pytest.fail(f"{page}: {line!r} does not parse: {e}")


def test_ci_page_has_both_jobs_and_their_parts():
    text = (ROOT / "docs" / "ci.md").read_text()
    for needle in ("## GitHub Actions", "## GitLab CI", "povray libllvm19", "actions/cache", "upload-artifact",
                   "summary.md", "RAYCHECK_CACHE_DIR", "junit: out/junit.xml", "merge_requests"):
        assert needle in text, needle
