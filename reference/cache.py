"""A disk cache for reference results.

Entries are keyed by a hash of everything that determines the result: the
exported scene text, the options and the renderer's version. Each entry is one
``.npz`` file written atomically, so concurrent runs and interrupted runs never
leave a broken entry. The location follows the platform convention:
``$RAYCHECK_CACHE_DIR``, else ``$XDG_CACHE_HOME/raycheck``, else
``~/.cache/raycheck``.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["cache_dir", "cache_key", "cached"]


def cache_dir() -> Path:
    """The cache folder (created on first write)."""
    if os.environ.get("RAYCHECK_CACHE_DIR"):
        return Path(os.environ["RAYCHECK_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "raycheck"


def cache_key(**parts) -> str:
    """A stable hex key from keyword parts (strings, numbers, lists, dicts)."""
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:40]


def cached(key: str, compute: Callable[[], dict], *, no_cache: bool = False) -> tuple[dict, bool]:
    """Return ``compute()``'s dict of arrays/scalars, from the cache where possible.

    Returns
    -------
    result : dict
        The arrays (and 0-d scalars) computed or loaded.
    hit : bool
        True when the result came from the cache.
    """
    path = cache_dir() / f"{key}.npz"
    if not no_cache and path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}, True
        except (OSError, ValueError):
            pass  # a damaged entry is recomputed and replaced
    result = compute()
    if not no_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".npz", dir=path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **{k: np.asarray(v) for k, v in result.items()})
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return result, False
