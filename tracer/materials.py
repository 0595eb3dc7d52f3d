"""The material record: a classic finish, and the default one an object without a material gets.

Its own module because both the scene model (:mod:`.scene`) and the render-size limits
(:mod:`.limits`, which bound the light tree by the materials' reflect and transmit) need it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Material", "DEFAULT_MATERIAL"]


@dataclass(frozen=True)
class Material:
    """A classic finish (POV-Ray 3.7's model, see docs/shading.md)."""

    name: str = "default"
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.1
    diffuse: float = 0.6
    specular: float = 0.0
    shininess: float = 40.0
    reflect: float = 0.0
    transmit: float = 0.0
    ior: float = 1.0


DEFAULT_MATERIAL = Material()
