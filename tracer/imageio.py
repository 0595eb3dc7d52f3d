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
import tempfile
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


# ---- The library-free format: a folder of .npy files ---------------------------------
#
# A tracer in any language can write NumPy's .npy (a short text header plus the
# raw little-endian array), so ``frame.npyd/`` holds one file per channel group
# and float64 tracers keep float64 positions. docs/tracer-contract.md specifies it.

NPYD_SUFFIX = ".npyd"
# group file -> (channel names, trailing dimension or None for a (rows, cols) array)
NPYD_GROUPS = {
    "rgb": (("R", "G", "B"), 3),
    "Z": (("Z",), None),
    "P": (("P.X", "P.Y", "P.Z"), 3),
    "N": (("N.X", "N.Y", "N.Z"), 3),
    "id": (("id",), None),
}
_NPYD_FLOATS = ("<f4", "<f8")
_NPYD_INTS = ("<i4", "<i8")

__all__ += ["NPYD_SUFFIX", "is_npyd", "read_npyd", "write_npyd", "read_frame"]


def is_npyd(path: str | os.PathLike) -> bool:
    """Whether ``path`` names the folder format (by its extension, ``.npyd``)."""
    return Path(path).suffix.lower() == NPYD_SUFFIX


def _load_npy(path: Path, folder: Path, allowed: tuple[str, ...]) -> np.ndarray:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise UsageError(f"{folder}: {path.name}: not a readable .npy file ({' '.join(str(e).split())})") from None
    if not isinstance(arr, np.ndarray) or arr.dtype.str not in allowed:
        raise UsageError(f"{folder}: {path.name}: expected dtype {' or '.join(allowed)}, got {arr.dtype.str}")
    return arr


def read_npyd(path: str | os.PathLike) -> dict:
    """Read a ``.npyd`` folder into a frame (the same channel names as :func:`read_exr`).

    Files (all optional except the colour; each ``(rows, cols)`` or ``(rows, cols, k)``,
    C order, little-endian float32/float64; ``id`` int32/int64):
    ``rgb.npy`` (rows, cols, 3) or ``R.npy``, ``G.npy``, ``B.npy``; ``Z.npy``;
    ``P.npy`` and ``N.npy`` (rows, cols, 3); ``id.npy``; ``lit.npy`` (rows, cols, L),
    light K in ``lit[..., K]``. Float arrays keep their dtype (float64 stays float64);
    ``id`` is returned as int64.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise UsageError(f"{folder}: expected a folder of .npy files (the .npyd format, docs/tracer-contract.md)")
    frame: dict[str, np.ndarray] = {}
    shape = None

    def check(name, arr, trailing):
        nonlocal shape
        want_nd = 2 if trailing is None else 3
        if arr.ndim != want_nd or (trailing is not None and trailing > 0 and arr.shape[2] != trailing):
            need = "(rows, cols)" if trailing is None else f"(rows, cols, {trailing if trailing > 0 else 'L'})"
            raise UsageError(f"{folder}: {name}.npy has shape {arr.shape}, expected {need}")
        if shape is None:
            shape = arr.shape[:2]
        elif arr.shape[:2] != shape:
            raise UsageError(f"{folder}: {name}.npy is {arr.shape[:2]}, other channels are {shape}")

    if (folder / "rgb.npy").exists():
        arr = _load_npy(folder / "rgb.npy", folder, _NPYD_FLOATS)
        check("rgb", arr, 3)
        frame.update({c: arr[..., i] for i, c in enumerate("RGB")})
    else:
        for c in "RGB":
            if (folder / f"{c}.npy").exists():
                arr = _load_npy(folder / f"{c}.npy", folder, _NPYD_FLOATS)
                check(c, arr, None)
                frame[c] = arr
    for group in ("Z", "P", "N", "id"):
        f = folder / f"{group}.npy"
        if not f.exists():
            continue
        names, trailing = NPYD_GROUPS[group]
        arr = _load_npy(f, folder, _NPYD_INTS if group == "id" else _NPYD_FLOATS)
        check(group, arr, trailing)
        if trailing is None:
            frame[names[0]] = arr.astype(np.int64) if group == "id" else arr
        else:
            frame.update({c: arr[..., i] for i, c in enumerate(names)})
    if (folder / "lit.npy").exists():
        arr = _load_npy(folder / "lit.npy", folder, _NPYD_FLOATS)
        check("lit", arr, 0)
        frame.update({f"lit.{k}": arr[..., k] for k in range(arr.shape[2])})
    if not frame:
        raise UsageError(f"{folder}: holds none of rgb.npy, R.npy, Z.npy, P.npy, N.npy, id.npy, lit.npy")
    return {k: np.ascontiguousarray(v) for k, v in frame.items()}


def write_npyd(path: str | os.PathLike, frame: dict, *, dtype=np.float64) -> Path:
    """Write a frame as a ``.npyd`` folder (float64 by default; ``id`` int32), atomically.

    The folder is assembled beside the target and renamed into place, so a
    failed write never leaves a partial image; an existing target is replaced.
    """
    path = Path(path)
    if not is_npyd(path):
        raise UsageError(f"{path}: the folder format needs a name ending in .npyd")
    path.parent.mkdir(parents=True, exist_ok=True)

    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", suffix=NPYD_SUFFIX, dir=path.parent))
    old = None
    try:
        np.save(tmp / "rgb.npy", np.stack([np.asarray(frame[c], dtype) for c in "RGB"], -1))
        if "Z" in frame:
            np.save(tmp / "Z.npy", np.asarray(frame["Z"], dtype))
        for g in ("P", "N"):
            if f"{g}.X" in frame:
                np.save(tmp / f"{g}.npy", np.stack([np.asarray(frame[f"{g}.{a}"], dtype) for a in "XYZ"], -1))
        if "id" in frame:
            np.save(tmp / "id.npy", np.asarray(frame["id"], np.int32))
        lits = sorted((c for c in frame if c.startswith("lit.")), key=lambda c: int(c.split(".")[1]))
        if lits:
            np.save(tmp / "lit.npy", np.stack([np.asarray(frame[c], dtype) for c in lits], -1))
        os.chmod(tmp, 0o777 & ~_umask())
        if path.exists():
            old = path.with_name(f".old-{os.getpid()}-{path.name}")
            os.replace(path, old)
        os.replace(tmp, path)
    finally:
        import shutil

        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists():
            shutil.rmtree(old, ignore_errors=True)
    return path


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def read_frame(path: str | os.PathLike) -> dict:
    """Read a tracer's output by its extension: ``.npyd`` folder or OpenEXR."""
    return read_npyd(path) if is_npyd(path) else read_exr(path)
