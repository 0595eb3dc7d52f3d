"""The API reference (docs/api.md), generated from the docstrings of every public module.

Stage: documentation. A module is public when it has ``__all__``; the page lists
each of its names with its signature and docstring (classes with their public
methods). Regenerate after changing a public docstring or signature::

    python -m raycheck.apidoc > docs/api.md

A test checks that the page is current, as it does for docs/scene-format.md.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re

__all__ = ["public_modules", "api_markdown"]

ROOTS = ("raycheck", "raycheck.tracer", "raycheck.exporters", "raycheck.reference", "raycheck.reports")


def public_modules() -> list[str]:
    """Names of the modules with ``__all__`` under the raycheck namespace, sorted."""
    names = set()
    for root in ROOTS:
        pkg = importlib.import_module(root)
        names.add(root)
        for info in pkgutil.walk_packages(pkg.__path__, prefix=root + "."):
            leaf = info.name.rsplit(".", 1)[-1]
            if leaf.startswith("_"):
                continue
            names.add(info.name)
    out = []
    for name in sorted(names):
        if name == "raycheck.apidoc" or name.startswith("raycheck.__"):
            continue
        mod = importlib.import_module(name)
        if getattr(mod, "__all__", None):
            out.append(name)
    return out


def _clean(text: str) -> str:
    return re.sub(r" at 0x[0-9a-fA-F]+", "", text)


class _Sorted:
    """A set default shown with its items sorted: a set's own repr follows the hash seed, so the page would
    change from run to run."""

    def __init__(self, value: set | frozenset):
        self.value = value

    def __repr__(self) -> str:
        items = ", ".join(sorted(map(repr, self.value)))
        if isinstance(self.value, frozenset):
            return f"frozenset({{{items}}})" if items else "frozenset()"
        return f"{{{items}}}" if items else "set()"


def _signature(obj) -> str:
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return "(...)"
    params = [p.replace(default=_Sorted(p.default)) if isinstance(p.default, (set, frozenset)) else p
              for p in sig.parameters.values()]
    return _clean(str(sig.replace(parameters=params)))


def _doc(obj) -> str:
    return (inspect.getdoc(obj) or "*(no docstring)*").strip()


def _first_paragraph(obj) -> str:
    return _doc(obj).split("\n\n")[0]


def _entry(modname: str, name: str, obj) -> list[str]:
    if inspect.isclass(obj):
        lines = [f"### class `{name}{_signature(obj)}`", "", _doc(obj), ""]
        for meth_name, meth in sorted(vars(obj).items()):
            if meth_name.startswith("_") or not (inspect.isfunction(meth) or isinstance(meth, (property,
                                                                                                staticmethod,
                                                                                                classmethod))):
                continue
            target = meth.fget if isinstance(meth, property) else getattr(meth, "__func__", meth)
            sig = "" if isinstance(meth, property) else _signature(target)
            lines += [f"- `{meth_name}{sig}`" + (" (property)" if isinstance(meth, property) else "")
                      + f": {_first_paragraph(target).replace(chr(10), ' ')}"]
        return lines + [""]
    if callable(obj):
        return [f"### `{name}{_signature(obj)}`", "", _doc(obj), ""]
    return [f"### `{name}`", "", f"A module constant of type `{type(obj).__name__}`.", ""]


def api_markdown() -> str:
    """The whole page as Markdown."""
    mods = public_modules()
    lines = ["# API reference", "",
             "Generated from the docstrings by `python -m raycheck.apidoc > docs/api.md`; do not edit by hand.",
             "Each module's public names are its `__all__`; everything else may change in any release",
             "(CHANGELOG.md states the deprecation policy).", "", "## Modules", ""]
    lines += [f"- [`{m}`](#{m.replace('.', '')})" for m in mods] + [""]
    for m in mods:
        mod = importlib.import_module(m)
        lines += [f"## {m}", "", _doc(mod), ""]
        for name in mod.__all__:
            obj = getattr(mod, name, None)
            if obj is None:
                continue
            lines += _entry(m, name, obj)
    return "\n".join(lines).rstrip() + "\n"


if __name__ == "__main__":
    print(api_markdown(), end="")
