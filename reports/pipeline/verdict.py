"""Stage 6, verdict: one verdict per scene, with one line per reason it is not PASS."""

from __future__ import annotations

from .model import SceneResult, Verdict, scene_verdict

__all__ = ["decide"]


def decide(res: SceneResult) -> SceneResult:
    """Set ``res.verdict`` and ``res.reasons`` from its gates, references and error."""
    reasons = []
    if res.error:
        reasons.append(res.error)
    for name, info in res.references.items():
        if info.get("status") == "error":
            reasons.append(f"{name} failed: {info.get('reason')}")
        elif info.get("status") == "missing":
            reasons.append(f"{name} is missing: {info.get('reason')}")
    for g in res.gates:
        if g.status == "fail":
            reasons.append(g.message())
        elif g.status == "incomplete" and not g.why.startswith(f"{g.reference} is missing") \
                and not g.why.startswith(f"{g.reference} failed"):
            reasons.append(f"{g.key} incomplete: {g.message()}")
        elif g.status == "not_supported":
            reasons.append(f"{g.key} not supported: {g.why}")
    res.verdict = scene_verdict(res)
    if res.verdict is Verdict.PASS:
        reasons = []
    res.reasons = reasons
    return res
