"""Filtered ("dirty") derivatives on sample times."""

from __future__ import annotations

import numpy as np

from companion.arrays import FloatArray


class DirtyDerivative:
    """First-order filtered derivative ``s / (tau s + 1)``, discretised by backward Euler.

    ``y_k = (tau y_{k-1} + x_k - x_{k-1}) / (tau + dt_k)``: exact for any
    ``dt_k`` (variable sample times are fine). The first call returns zeros.

    Parameters
    ----------
    tau : float
        Filter time constant [s]; 0 gives the raw backward difference.
    n : int
        Signal width.
    """

    def __init__(self, tau: float, n: int) -> None:
        if tau < 0:
            raise ValueError(f"DirtyDerivative tau must be >= 0, got {tau}")
        self.tau = float(tau)
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next call returns zeros."""
        self._x: FloatArray | None = None
        self._y = np.zeros(self.n)

    def step(self, x: FloatArray, dt: float) -> FloatArray:
        """Advance by one sample ``x`` taken ``dt`` after the previous one.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The new sample (any unit u).
        dt : float
            Time since the previous sample [s].

        Returns
        -------
        ndarray, shape (n,)
            The filtered derivative (a copy) [u/s].
        """
        if self._x is None or dt <= 0.0:
            if self._x is None:
                self._x = np.array(x, dtype=float)
            return self._y.copy()
        self._y = (self.tau * self._y + (x - self._x)) / (self.tau + dt)
        self._x = np.array(x, dtype=float)
        return self._y.copy()


class LowPass:
    """First-order low-pass ``1 / (tau s + 1)`` by backward Euler, on sample times.

    ``y_k = (tau y_{k-1} + dt_k x_k) / (tau + dt_k)``; the first call returns
    ``x``; ``dt = 0`` holds the output; ``tau = 0`` passes ``x`` through.
    """

    def __init__(self, tau: float, n: int) -> None:
        if tau < 0:
            raise ValueError(f"LowPass tau must be >= 0, got {tau}")
        self.tau = float(tau)
        self.n = n
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next call passes its input through."""
        self._y: FloatArray | None = None

    def step(self, x: FloatArray, dt: float) -> FloatArray:
        """Filter one sample taken ``dt`` after the previous one.

        Parameters
        ----------
        x : ndarray, shape (n,)
            The new sample (any unit).
        dt : float
            Time since the previous sample [s].

        Returns
        -------
        ndarray, shape (n,)
            The filtered value (a copy), unit of ``x``.
        """
        if self._y is None or self.tau == 0.0:
            self._y = np.array(x, dtype=float)
        elif dt > 0.0:
            self._y = (self.tau * self._y + dt * x) / (self.tau + dt)
        return self._y.copy()
