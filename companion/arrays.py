"""Array type aliases for annotations (``numpy.typing``), defined once.

The shape and the units of an array are stated in the docstring that uses it.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]
"""A float64 array of any shape."""

__all__ = ["FloatArray"]
