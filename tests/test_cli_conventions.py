"""The command line's conventions: version, usage errors, -v/-q, help, configuration, completion, examples.

Checked through the public entry points (``raycheck.cli.main``, the installed
``raycheck`` program, ``raycheck.config``) against independent sources: the
version in pyproject.toml, the RAYCHECK_* variables grepped from the source,
argcomplete's own shell protocol.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

import raycheck
from raycheck import config
from raycheck.cli import _parser, main, verbosity
from raycheck.tracer import load_scene

ROOT = Path(__file__).resolve().parents[1]
PROGRAM = Path(sys.executable).with_name("raycheck")
PACKAGE_DIRS = ("raycheck", "tracer", "exporters", "reference", "reports")


def _subparsers(p):
    act = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return act.choices


def test_version_has_one_source(capsys):
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert raycheck.__version__ == version("raycheck") == declared, "reinstall: pip install --no-deps -e ."
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"raycheck {declared}"


def test_usage_error_is_one_line_with_one_prefix(capsys):
    assert main([]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("raycheck: ") and "raycheck: raycheck" not in err
    assert main(["suite", "-j", "many"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("raycheck: suite: argument -j") and err.count("raycheck:") == 1


def _all_parsers(p, prefix="raycheck"):
    yield prefix, p
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sp in a.choices.items():
                yield from _all_parsers(sp, f"{prefix} {name}")


def test_every_option_of_every_command_has_help():
    missing = []
    for name, sp in _all_parsers(_parser()):
        for a in sp._actions:
            if isinstance(a, argparse._SubParsersAction):  # each command needs its one-line help
                missing += [f"{name} {c.dest}" for c in a._choices_actions if not c.help]
            elif a.help is None and not isinstance(a, argparse._HelpAction):
                missing.append(f"{name} {a.option_strings or a.dest}")
    assert not missing, f"options without help: {missing}"


def test_counted_verbose_and_quiet_on_every_command():
    p = _parser()
    for name, sp in _subparsers(p).items():
        kinds = {s: type(sp._option_string_actions[s]).__name__ for s in ("-v", "-q")}
        assert kinds == {"-v": "_CountAction", "-q": "_CountAction"}, name
    a = p.parse_args(["suite", "-vv", "-q"])
    assert verbosity(a) == 1
    assert verbosity(p.parse_args(["schema", "-qq"])) == -2


def _source_variables() -> set[str]:
    found = set()
    for d in PACKAGE_DIRS:
        for f in (ROOT / d).rglob("*.py"):
            found |= set(re.findall(r"RAYCHECK_[A-Z_]+[A-Z]", f.read_text()))
    return found


def test_help_lists_exit_statuses_and_every_environment_variable(capsys):
    assert main(["--help"]) == 0
    top = capsys.readouterr().out
    for code in ("0  success", "1  failure", "2  bad input or usage", "3  a reference"):
        assert code in top
    variables = _source_variables()
    assert {"RAYCHECK_CACHE_DIR", "RAYCHECK_POVRAY", "RAYCHECK_MITSUBA_VARIANT", "RAYCHECK_THREADS",
            "RAYCHECK_DEBUG", "RAYCHECK_STRICT"} <= variables
    docs = (ROOT / "docs" / "configuration.md").read_text()
    test_only = set(re.findall(r"RAYCHECK_[A-Z_]+[A-Z]", docs.split("### For raycheck's own tests")[1]
                               .split("\n## ")[0]))
    for v in variables:
        assert v in docs, f"{v} is read by the code but not documented in docs/configuration.md"
        assert v in top or v in test_only, f"{v} is read by the code but not listed in --help"
    assert main(["suite", "--help"]) == 0
    assert "exit status:" in capsys.readouterr().out


def test_configuration_page_is_current():
    docs = (ROOT / "docs" / "configuration.md").read_text()
    assert config.markdown_table() in docs, "regenerate the table: python -c 'from raycheck.config import " \
                                            "markdown_table; print(markdown_table())'"


# ---- [tool.raycheck]: CLI > env > config > defaults -------------------------------------


@pytest.fixture
def project(tmp_path, monkeypatch):
    for s in config.SETTINGS:
        if s.env:  # set, then delete: monkeypatch restores the caller's environment afterwards
            monkeypatch.setenv(s.env, "x")
            monkeypatch.delenv(s.env)
    (tmp_path / "pyproject.toml").write_text('[tool.raycheck]\nstrict = true\njobs = 3\ncache_dir = "rc-cache"\n'
                                             'threads = 2\n')
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    monkeypatch.chdir(sub)
    return tmp_path


def test_precedence_cli_over_env_over_config_over_default(project, monkeypatch):
    cfg = config.load_config()
    assert cfg.path == project / "pyproject.toml"  # found from two folders below
    assert config.resolve("jobs", None, config=cfg) == 3                 # config
    assert config.resolve("jobs", 5, config=cfg) == 5                    # CLI over config
    assert config.resolve("strict", None, config=cfg) is True
    monkeypatch.setenv("RAYCHECK_STRICT", "0")
    assert config.resolve("strict", None, config=cfg) is False           # env over config
    assert config.resolve("strict", True, config=cfg) is True            # CLI over env
    assert config.resolve("tracer", None, config=cfg) is None            # default
    # No -j, no config: None, which the suite's run hooks take as every core (issue 18).
    assert config.resolve("jobs", None, config=config.Config(None, {})) is None
    # Relative paths are relative to the pyproject.toml's folder, and reach library code through the env.
    assert cfg.values["cache_dir"] == str(project / "rc-cache")
    monkeypatch.setenv("RAYCHECK_THREADS", "7")
    config.apply_environment(cfg)
    assert os.environ["RAYCHECK_CACHE_DIR"] == str(project / "rc-cache")
    assert os.environ["RAYCHECK_THREADS"] == "7"                         # env kept over config
    from raycheck.reference.cache import cache_dir

    assert Path(cache_dir()) == project / "rc-cache"


def test_config_reaches_the_suite_command(project, monkeypatch, capsys):
    scene = project / "one.yaml"
    doc = yaml.safe_load((ROOT / "raycheck" / "examples" / "quickstart.yaml").read_text())
    doc["camera"]["resolution"] = [16, 12]
    doc["suite"] = {"references": ["povray"]}
    scene.write_text(yaml.safe_dump(doc))
    monkeypatch.setenv("RAYCHECK_POVRAY", str(project / "no-povray"))
    # The scene is INCOMPLETE (no POV-Ray): exit 3, unless allow_incomplete says 0.
    assert main(["suite", str(scene), "-q"]) == 3          # the default
    (project / "pyproject.toml").write_text("[tool.raycheck]\nallow_incomplete = true\n")
    assert main(["suite", str(scene), "-q"]) == 0          # allow_incomplete = true from [tool.raycheck]
    monkeypatch.setenv("RAYCHECK_ALLOW_INCOMPLETE", "0")
    assert main(["suite", str(scene), "-q"]) == 3          # the environment overrides it
    assert main(["suite", str(scene), "-q", "--allow-incomplete"]) == 0  # the option overrides the environment


def test_bad_config_is_one_line(project, capsys):
    (project / "pyproject.toml").write_text("[tool.raycheck]\njobs = \"four\"\n")
    assert main(["examples"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pyproject.toml: [tool.raycheck] jobs = 'four': expected a positive integer" in err
    (project / "pyproject.toml").write_text("[tool.raycheck]\ncolour = 1\n")
    assert main(["examples"]) == 2
    assert "unknown key 'colour'" in capsys.readouterr().err


# ---- completion, through argcomplete's own protocol with the installed program ------------


def test_completion_of_a_command_name(tmp_path):
    out = tmp_path / "completions"
    line = "raycheck su"
    env = dict(os.environ, _ARGCOMPLETE="1", _ARGCOMPLETE_SHELL="bash", COMP_LINE=line, COMP_POINT=str(len(line)),
               COMP_TYPE="9", _ARGCOMPLETE_IFS="\n", _ARGCOMPLETE_STDOUT_FILENAME=str(out))
    subprocess.run([str(PROGRAM)], env=env, check=True, timeout=60, capture_output=True)
    assert out.read_text().split() == ["suite"]
    line = "raycheck suite --no-c"
    env.update(COMP_LINE=line, COMP_POINT=str(len(line)))
    subprocess.run([str(PROGRAM)], env=env, check=True, timeout=60, capture_output=True)
    assert out.read_text().split() == ["--no-cache"]
    line = "raycheck render --example q"
    env.update(COMP_LINE=line, COMP_POINT=str(len(line)))
    subprocess.run([str(PROGRAM)], env=env, check=True, timeout=60, capture_output=True)
    assert out.read_text().split() == ["quickstart"]


def test_completion_hook_names_the_program(capsys):
    for shell in ("bash", "zsh"):
        assert main(["completion", shell]) == 0
        assert "raycheck" in capsys.readouterr().out
    assert "PYTHON_ARGCOMPLETE_OK" in (ROOT / "raycheck" / "cli.py").read_text()[:1024]


# ---- shipped examples ---------------------------------------------------------------------


def test_examples_are_listed_printed_and_rendered(tmp_path, capsys):
    assert main(["examples"]) == 0
    listed = [ln.split()[0] for ln in capsys.readouterr().out.splitlines() if ln.strip()]
    assert {"quickstart", "showcase"} <= set(listed)
    for name in listed:
        assert main(["examples", name]) == 0
        text = capsys.readouterr().out
        p = tmp_path / f"{name}.yaml"
        p.write_text(text)
        load_scene(p)  # every shipped example is a valid scene
    out = tmp_path / "q.png"
    assert main(["render", "--example", "quickstart", "-o", str(out), "-q"]) == 0 and out.stat().st_size > 0
    assert main(["render", "--example", "nope", "-o", str(out)]) == 2
    assert "no such example; expected one of" in capsys.readouterr().err
    assert main(["plan", "--example", "showcase", str(tmp_path / "q.yaml")]) == 2


def test_qq_leaves_only_errors(capsys):
    assert main(["examples", "-qq"]) == 0
    out, err = capsys.readouterr()
    assert out == "" and err == ""
    assert main(["examples", "nope", "-qq"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("raycheck: --example 'nope'")
    assert main(["examples", "-q"]) == 0
    out, err = capsys.readouterr()
    assert "quickstart" in out and err == ""


def test_suite_jobs_default_to_every_core(monkeypatch):
    # -j unset: as many scene processes as cores (a cold suite waits on reference processes).
    from raycheck.reports.services import hooks

    seen = {}

    def fake(dask, *, jobs):
        seen["jobs"] = jobs
        raise RuntimeError("stop")

    monkeypatch.setattr(hooks, "make_executor", fake)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1, 2})
    args = _parser().parse_args(["suite"])
    assert args.jobs is None
    with pytest.raises(RuntimeError), hooks.running(args, 5):
        pass
    assert seen["jobs"] == 3
    with pytest.raises(RuntimeError), hooks.running(_parser().parse_args(["suite", "-j", "1"]), 5):
        pass
    assert seen["jobs"] == 1
