"""Multi-channel images: the channel layout shared by our tracer and the references.

A frame is a ``dict`` from channel name to a (rows, cols) array:

- ``R, G, B``: linear radiance;
- ``Z``: distance from the eye to the first hit along the pixel-centre ray, +inf on a miss;
- ``P.X, P.Y, P.Z``: world hit point (0 on a miss);
- ``N.X, N.Y, N.Z``: outward world unit normal (0 on a miss);
- ``id``: index of the top-level object, -1 on a miss;
- ``lit.K``: light K's shadow transmittance at the primary hit (1 lit, 0 shadowed).

Files are written atomically (temporary file, then rename), so a failed write
never leaves half an image behind.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import RenderError, UsageError
from .safeio import atomic_write

__all__ = ["CHANNEL_ORDER", "ordered_channels", "write_image", "read_exr", "stack_rgb", "linear_to_srgb"]

CHANNEL_ORDER = ["R", "G", "B", "Z", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "id"]


def ordered_channels(frame: dict) -> list[str]:
    """Channel names of ``frame`` in the canonical order (lit.K last, by K)."""
    known = [c for c in CHANNEL_ORDER if c in frame]
    lits = sorted((c for c in frame if c.startswith("lit.")), key=lambda c: int(c.split(".")[1]))
    rest = sorted(c for c in frame if c not in known and c not in lits)
    return known + lits + rest


def stack_rgb(frame: dict) -> np.ndarray:
    """(rows, cols, 3) float64 RGB of a frame."""
    return np.stack([frame["R"], frame["G"], frame["B"]], axis=-1).astype(float)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function on linear values clipped to [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _check_finite(path: Path, names: list[str], data: np.ndarray) -> None:
    # In the stored type: a radiance of 1e39 is finite in float64 and inf in float32.
    # Z may be +inf (a miss, by the channel layout); nothing may be NaN.
    for i, c in enumerate(names):
        ch = data[..., i]
        if not np.issubdtype(ch.dtype, np.floating):
            continue
        bad = np.isnan(ch) | (np.isinf(ch) if c != "Z" else np.isneginf(ch))
        if bad.any():
            r, col = np.argwhere(bad)[0]
            raise RenderError(f"{path}: channel {c} is not finite in {ch.dtype} at row {r}, column {col} "
                              f"({int(bad.sum())} pixels); nothing was written")


def write_image(path: str | os.PathLike, frame: dict, *, metadata: dict | None = None) -> Path:
    """Write a frame as multi-channel float32 OpenEXR, or as 8-bit sRGB PNG.

    Parameters
    ----------
    path : str or Path
        ``.exr`` keeps every channel; ``.png`` keeps sRGB-encoded R, G, B.
    frame : dict of str to (rows, cols) array
    metadata : dict, optional
        String attributes stored in the EXR header (provenance).
    """
    import OpenImageIO as oiio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".exr", ".png"):
        raise UsageError(f"{path}: output must end in .exr or .png")
    if suffix == ".png":
        _check_finite(path, ["R", "G", "B"], stack_rgb(frame))
        rgb = linear_to_srgb(stack_rgb(frame))
        data = np.round(rgb * 255.0).astype(np.uint8)
        names = ["R", "G", "B"]
        spec = oiio.ImageSpec(data.shape[1], data.shape[0], 3, oiio.UINT8)
    else:
        names = ordered_channels(frame)
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below, in float32
            data = np.stack([np.asarray(frame[c], np.float32) for c in names], axis=-1)
        spec = oiio.ImageSpec(data.shape[1], data.shape[0], len(names), oiio.FLOAT)
        spec.attribute("compression", "zip")
        _check_finite(path, names, data)
    spec.channelnames = tuple(names)
    for k, v in (metadata or {}).items():
        spec.attribute(f"raycheck:{k}", str(v))
    try:
        with atomic_write(path, suffix=path.suffix) as tmp:
            out = oiio.ImageOutput.create(str(tmp))
            if out is None or not out.open(str(tmp), spec):
                raise RenderError(f"{path}: cannot write image ({' '.join(oiio.geterror().split())})")
            ok = out.write_image(np.ascontiguousarray(data))
            ok = out.close() and ok
            if not ok:
                raise RenderError(f"{path}: cannot write image ({' '.join(out.geterror().split())}); "
                                  "nothing was written")
    except OSError as e:
        raise RenderError(f"{path}: cannot write image ({e.strerror or e}); nothing was written") from None
    return path


def read_exr(path: str | os.PathLike) -> dict:
    """Read a multi-channel EXR into a frame (float32 arrays; ``id`` as int)."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise UsageError(f"{path}: cannot read image ({oiio.geterror()})")
    try:
        spec = inp.spec()
        data = inp.read_image(format=oiio.FLOAT)
    finally:
        inp.close()
    if data is None:
        raise UsageError(f"{path}: cannot read image pixels")
    data = np.asarray(data).reshape(spec.height, spec.width, spec.nchannels)
    frame = {name: data[..., i] for i, name in enumerate(spec.channelnames)}
    if "id" in frame:
        frame["id"] = np.round(frame["id"]).astype(np.int64)
    return frame
