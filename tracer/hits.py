"""The nearest hits of a batch of rays, as the engine and the compiled kernels return them.

Its own module, below both: the engine calls the kernels, and the kernels build ``Hits``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Hits"]


@dataclass
class Hits:
    """Nearest hits of a batch of rays (structure of arrays).

    Attributes
    ----------
    t : (n,) float, inf on a miss
    obj : (n,) int, top-level object index, -1 on a miss
    leaf : (n,) int, leaf primitive index, -1 on a miss
    part : (n,) int, surface part of that leaf, -1 on a miss
    sign : (n,) int8, +1 or -1 (a CSG-subtracted surface faces the other way)
    """

    t: np.ndarray
    obj: np.ndarray
    leaf: np.ndarray
    part: np.ndarray
    sign: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.obj >= 0
