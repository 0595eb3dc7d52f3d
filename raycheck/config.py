"""``[tool.raycheck]`` configuration, and its precedence against the CLI and the environment.

Stage: configuration. A setting comes from the first of

1. the command line (``--strict``, ``-j 4``, ...),
2. its environment variable (``RAYCHECK_STRICT=1``, ...),
3. ``[tool.raycheck]`` in the nearest ``pyproject.toml`` that has such a table,
   searched from the working folder upwards (as pytest and ruff look for theirs),
4. the built-in default,

so a project can state its settings once, CI can override them with a variable,
and a person at the terminal overrides both. Settings that library code reads
from the environment (the cache folder, the POV-Ray program, Mitsuba's variant,
the render thread count and backend) reach it through that variable: a config value is exported
into ``os.environ`` only where the variable is not already set, which keeps the
order above and passes the value on to child processes.

Relative paths in the file (``cache_dir``, ``povray``) are relative to the
folder of that ``pyproject.toml``, as ruff does for its paths.
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from raycheck.tracer.errors import UsageError

__all__ = ["Setting", "SETTINGS", "Config", "find_config", "load_config", "resolve", "apply_environment",
           "apply_to_args", "markdown_table"]


@dataclass(frozen=True)
class Setting:
    """One ``[tool.raycheck]`` key.

    Attributes
    ----------
    key : str
        The key in ``[tool.raycheck]``.
    kind : type
        ``bool``, ``int`` or ``str`` (the TOML type expected).
    env : str or None
        The environment variable that overrides it.
    arg : str or None
        The attribute of the parsed command line that overrides it (None: no option).
    default : Any
        The built-in default.
    path : bool
        A path, relative to the configuration file's folder.
    help : str
        One line for the docs.
    """

    key: str
    kind: type
    env: str | None
    arg: str | None
    default: Any
    help: str
    path: bool = False


SETTINGS: tuple[Setting, ...] = (
    Setting("strict", bool, "RAYCHECK_STRICT", "strict", False,
            "the pytest fixture `raycheck_gate`: a reference that a gate needs but that is missing fails the "
            "test instead of skipping it (`raycheck suite` exits 3 on INCOMPLETE anyway)"),
    Setting("allow_incomplete", bool, "RAYCHECK_ALLOW_INCOMPLETE", "allow_incomplete", False,
            "`raycheck suite` and `compare` exit 0 when scenes are INCOMPLETE (a reference missing, e.g. a laptop "
            "without POV-Ray; `--allow-incomplete`); FAIL still exits 1"),
    Setting("jobs", int, None, "jobs", None, "scenes run at once by `raycheck suite` (`-j`); default: every core "
            "of this process (`--dask` instead: 1)"),
    Setting("tracer", str, None, "tracer", None,
            "the tracer command to check, with {scene} and {out} (`--tracer`); default: raycheck's own"),
    Setting("cache_dir", str, "RAYCHECK_CACHE_DIR", None, None,
            "folder of the reference-render cache, and of the compiled kernels in its `numba/` (`raycheck warm`; "
            "default: $XDG_CACHE_HOME/raycheck or ~/.cache/raycheck)",
            path=True),
    Setting("cache_max_size", str, "RAYCHECK_CACHE_MAX_SIZE", None, None,
            "size cap of the reference-render cache, e.g. `500M` or `2G` (`0` or `none`: no cap; default `2G`)"),
    Setting("povray", str, "RAYCHECK_POVRAY", None, None, "the POV-Ray 3.7 program (default: `povray` on PATH)",
            path=True),
    Setting("povray_sandbox", str, "RAYCHECK_POVRAY_SANDBOX", None, None,
            "how POV-Ray runs isolated: `auto` (default), `require`, `namespace`, `userns` or `off`"),
    Setting("mitsuba_variant", str, "RAYCHECK_MITSUBA_VARIANT", None, None,
            "force a Mitsuba variant, e.g. `scalar_rgb` (default: `llvm_ad_rgb` where libLLVM loads)"),
    Setting("threads", int, "RAYCHECK_THREADS", None, None,
            "threads raycheck's own tracer renders with (`render --threads`; default: every core)"),
    Setting("backend", str, "RAYCHECK_BACKEND", None, None,
            "intersection backend of raycheck's own tracer: `numba` (default) or `numpy` (`render --backend`)"),
)

_BY_KEY = {s.key: s for s in SETTINGS}
_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off", ""}


@dataclass(frozen=True)
class Config:
    """The ``[tool.raycheck]`` table that was found (``values`` checked and typed), and its file."""

    path: Path | None
    values: dict


def find_config(start: str | os.PathLike | None = None) -> Path | None:
    """The nearest ``pyproject.toml`` at or above ``start`` (default: the working folder) with ``[tool.raycheck]``."""
    here = Path(start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        candidate = folder / "pyproject.toml"
        if candidate.is_file():
            try:
                doc = tomllib.loads(candidate.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
                raise UsageError(f"{candidate}: not valid TOML ({e}); fix it or run from another folder") from None
            if isinstance(doc.get("tool"), dict) and "raycheck" in doc["tool"]:
                return candidate
    return None


def load_config(start: str | os.PathLike | None = None) -> Config:
    """Read and check ``[tool.raycheck]``; an unknown key or a wrong type is a one-line UsageError."""
    path = find_config(start)
    if path is None:
        return Config(None, {})
    table = tomllib.loads(path.read_text(encoding="utf-8"))["tool"]["raycheck"]
    if not isinstance(table, dict):
        raise UsageError(f"{path}: [tool.raycheck] must be a table of settings")
    values = {}
    for key, value in table.items():
        s = _BY_KEY.get(key)
        if s is None:
            raise UsageError(f"{path}: [tool.raycheck] has an unknown key {key!r}; expected one of "
                             + ", ".join(_BY_KEY))
        ok = isinstance(value, s.kind) and not (s.kind is int and isinstance(value, bool))
        if not ok or (s.kind is int and value < 1):
            want = {bool: "true or false", int: "a positive integer", str: "a string"}[s.kind]
            raise UsageError(f"{path}: [tool.raycheck] {key} = {value!r}: expected {want}")
        if s.path:
            value = str((path.parent / value).resolve()) if not os.path.isabs(value) else value
        values[key] = value
    return Config(path, values)


def _from_env(s: Setting) -> Any:
    raw = os.environ.get(s.env) if s.env else None
    if raw is None:
        return None
    if s.kind is bool:
        low = raw.strip().lower()
        if low in _TRUE:
            return True
        if low in _FALSE:
            return False
        raise UsageError(f"{s.env}={raw!r}: expected 1 or 0")
    if s.kind is int:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n < 1:
            raise UsageError(f"{s.env}={raw!r}: expected a positive integer")
        return n
    return raw


def resolve(key: str, cli_value: Any = None, *, config: Config) -> Any:
    """One setting's value: the CLI's (given: not None), else the environment's, else the config's, else the default."""
    s = _BY_KEY[key]
    if cli_value is not None:
        return cli_value
    env = _from_env(s)
    if env is not None:
        return env
    if key in config.values:
        return config.values[key]
    return s.default


def apply_environment(config: Config) -> None:
    """Export config values of env-backed settings whose variable is unset (env > config), for library and children."""
    for s in SETTINGS:
        if s.env and s.arg is None and s.key in config.values and os.environ.get(s.env) is None:
            os.environ[s.env] = str(config.values[s.key])


def apply_to_args(args, config: Config) -> None:
    """Fill the parsed command line's settings that were not given (None or False) from env, config and defaults."""
    for s in SETTINGS:
        if s.arg is None or not hasattr(args, s.arg):
            continue
        given = getattr(args, s.arg)
        if s.kind is bool:
            given = True if given else None  # a store_true flag can only say "yes"
        setattr(args, s.arg, resolve(s.key, given, config=config))


def markdown_table() -> str:
    """The settings as a Markdown table (docs/configuration.md embeds it; a test keeps it current)."""
    rows = ["| key | type | environment variable | option | default | meaning |",
            "| --- | --- | --- | --- | --- | --- |"]
    opt = {"strict": "`--strict`", "allow_incomplete": "`--allow-incomplete`", "jobs": "`-j N`",
           "tracer": "`--tracer CMD`"}
    for s in SETTINGS:
        default = "see meaning" if s.default is None else f"`{str(s.default).lower() if s.kind is bool else s.default}`"
        rows.append(f"| `{s.key}` | {s.kind.__name__} | {f'`{s.env}`' if s.env else '-'} | {opt.get(s.key, '-')} "
                    f"| {default} | {s.help} |")
    return "\n".join(rows)
