"""Gate objects and their results.

A gate compares one quantity of the tracer under test with one reference and
passes or fails against a threshold. Each gate is a declared object: its
name, the AOVs and references it needs, the fewest pixels (or rays) it must
compare to say anything, its thresholds per reference and precision class,
and a pure ``evaluate(inputs) -> GateResult``. The pipeline's plan lists the
gates a scene needs; the compare stage evaluates exactly those.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # annotations only: importing the gates does not load the tracer package
    from raycheck.tracer.scene import Scene

__all__ = ["GateResult", "Gate", "GateInputs", "Comparison", "threshold", "STATUSES", "PRECISIONS", "judge"]

# pass / fail: the gate ran; incomplete: it was needed but could not run (or
# compared too little); not_supported: the tracer declares it lacks what the
# gate needs; skip: the plan leaves it out by design (reported, never needed).
STATUSES = ("pass", "fail", "incomplete", "not_supported", "skip")
PRECISIONS = ("float64", "float32")


@dataclass
class GateResult:
    """The outcome of one gate of one scene against one reference.

    ``value`` and ``threshold`` are always the same metric, compared with
    ``op`` (``'<='``: the value must not exceed the threshold; ``'>='``: it
    must reach it). ``allowance`` names any slack applied beyond the
    threshold (storage rounding, tessellation bounds, the precision class).
    """

    name: str
    reference: str
    status: str
    metric: str = ""
    value: float | None = None
    threshold: float | None = None
    why: str = ""
    details: dict[str, Any] = field(default_factory=dict)
    op: str = "<="
    allowance: str = ""
    pixels: int | None = None
    min_pixels: int | None = None
    worst_pixels: list[list[int]] = field(default_factory=list)  # [[row, col], ...], worst first
    repro: str = ""  # a command that explains the worst pixel (raycheck probe SCENE --pixel R C)
    unit: str = "pixels"  # what ``pixels`` counts (``rays`` for the t-list gate)

    @property
    def key(self) -> str:
        return f"{self.name}[{self.reference}]" if self.reference else self.name

    def message(self) -> str:
        """One line: the gate, its value against its threshold (same metric), the allowance and why."""
        return gate_message(self.as_dict())

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for k in ("value", "threshold"):
            if d[k] is not None:
                d[k] = float(d[k])
        return d


def _g(x: Any) -> str:
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not np.isfinite(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.3g}"


def gate_message(g: dict[str, Any]) -> str:
    """The one-line message of a gate record (a ``GateResult.as_dict()``); shared by every output."""
    name = str(g.get("name") or "?")
    ref = g.get("reference")
    key = f"{name}[{ref}]" if ref else name
    st = g.get("status")
    parts = [key]
    num = (int, float, np.floating, np.integer)
    if isinstance(g.get("value"), num) and isinstance(g.get("threshold"), num) \
            and not isinstance(g.get("value"), bool):
        op = g.get("op") or "<="
        v, t = float(g["value"]), float(g["threshold"])
        ok = v <= t if op == "<=" else v >= t
        sym = {("<=", True): "<=", ("<=", False): ">", (">=", True): ">=", (">=", False): "<"}[(op, ok)]
        label = "limit" if op == "<=" else "minimum"
        metric = g.get("metric") or "value"
        parts.append(f"{metric} = {_g(v)} {sym} {label} {_g(t)}")
    elif g.get("metric"):
        parts.append(str(g["metric"]))
    if g.get("pixels") is not None and st == "incomplete" and g.get("min_pixels") is not None:
        parts.append(f"(compared {g['pixels']} {g.get('unit') or 'pixels'}, fewer than the minimum "
                     f"{g['min_pixels']})")
    if g.get("allowance"):
        parts.append(f"[allowance: {g['allowance']}]")
    if g.get("why"):
        parts.append(f"- {g['why']}")
    return " ".join(parts)


def threshold(scene: Scene, gate: str, reference: str, defaults: dict[str, float]) -> float:
    """The gate's threshold for this scene: the scene's ``suite.gates`` override or ``defaults[reference]``."""
    over = (getattr(scene, "suite", None) or {}).get("gates") or {}
    if gate in over and isinstance(over[gate], dict) and reference in over[gate]:
        return float(over[gate][reference])
    return float(defaults[reference])


def judge(name: str, ref: str, metric: str, value: float, thr: float, *, op: str = "<=", **kw: Any) -> GateResult:
    ok = value >= thr if op == ">=" else value <= thr
    return GateResult(name, ref, "pass" if ok else "fail", metric, float(value), float(thr), op=op, **kw)


@dataclass
class Comparison:
    """The pixel classification shared by every gate of one (tracer, reference) pair.

    Arrays have shape (rows, cols); ``P_*``/``N_*`` (rows, cols, 3) or None when a channel is missing.
    """

    id_ours: np.ndarray
    id_ref: np.ndarray
    band: np.ndarray
    interior: np.ndarray
    same: np.ndarray          # interior, both hit, same object
    P_ours: np.ndarray | None
    P_ref: np.ndarray | None
    N_ours: np.ndarray | None
    N_ref: np.ndarray | None
    Z_ours: np.ndarray | None
    Z_ref: np.ndarray | None
    scale: np.ndarray | float  # divisor of position errors (scene size, or Z/|cos| for float32 classes)
    scale_label: str
    allowed: np.ndarray | None  # extra allowed position error per pixel, world units
    report: dict[str, Any]


@dataclass
class GateInputs:
    """What a gate reads: plain data, computed by the earlier stages.

    Attributes
    ----------
    scene : Scene
    reference : str
        ``'povray'`` or ``'mitsuba'``.
    ours, ref : dict
        Frames (channel -> (rows, cols) array); ``ref`` is the reference's oracle frame.
    compare : Comparison, optional
        The shared pixel classification (gates.geometry.compare_frames).
    precision : str
        The tracer's precision class, ``'float64'`` or ``'float32'``.
    extra : dict
        Stage-specific data a gate needs (shadow verdicts, renders, t-lists).
    """

    scene: Scene
    reference: str
    ours: dict[str, Any]
    ref: dict[str, Any]
    compare: Comparison | None = None
    precision: str = "float64"
    extra: dict[str, Any] = field(default_factory=dict)

    def comparison(self) -> Comparison:
        """``compare``, which the compare stage computes before any gate that reads it runs."""
        assert self.compare is not None, "the compare stage sets compare before the geometry gates run"
        return self.compare


@dataclass(frozen=True)
class Gate:
    """A declared gate.

    Attributes
    ----------
    name : str
    references : tuple of str
        References it can be evaluated against.
    aovs : tuple of str
        Channels of the tracer's frame it reads (``'lit'`` means ``lit.0 .. lit.{L-1}``).
    min_pixels : int
        Fewer compared pixels (or rays) than this make the gate INCOMPLETE.
    thresholds : dict of str to float
        Per reference, the float64 class.
    float32 : dict of str to float
        Per reference, the float32 class (empty: the same as float64).
    doc : str
        One sentence for docs/gates.md.
    op : str
        ``'<='`` or ``'>='``.
    """

    name: str
    references: tuple[str, ...]
    aovs: tuple[str, ...]
    min_pixels: int
    thresholds: dict[str, float]
    doc: str
    float32: dict[str, float] = field(default_factory=dict)
    op: str = "<="
    unit: str = "pixels"

    def threshold(self, scene: Scene, reference: str, precision: str = "float64") -> float:
        table = self.float32 if precision == "float32" and reference in self.float32 else self.thresholds
        return threshold(scene, self.name, reference, table)

    def result(self, inp: GateInputs, metric: str, value: float, *, pixels: int, **kw: Any) -> GateResult:
        """Judge ``value`` against this gate's threshold; INCOMPLETE under the minimum pixel count."""
        thr = self.threshold(inp.scene, inp.reference, inp.precision)
        g = judge(self.name, inp.reference, metric, value, thr, op=self.op, pixels=int(pixels),
                  min_pixels=self.min_pixels, unit=self.unit, **kw)
        if pixels < self.min_pixels:
            g.status = "incomplete"
        if inp.precision == "float32" and self.float32:
            g.allowance = ", ".join(x for x in (g.allowance, "float32 precision class") if x)
        return g

    def evaluate(self, inp: GateInputs) -> GateResult:  # pragma: no cover - every gate overrides it
        raise NotImplementedError
