"""The reference sample, the trajectory interface and the value checks.

Frame: ENU inertial (x east, y north, z up), SI units. A trajectory is a pure
function of time: ``sample(t)`` has no side effects and may be called in any
order.

Errors: every check raises ``ValueError("<name>: <what is wrong and what is
allowed>")``, so ``companion.trajectory.config`` can prefix a key path
(``trajectory.time_scale: must be > 0, got -1``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from companion.arrays import FloatArray

_FLOAT64 = np.dtype(np.float64)

PHASES: tuple[str, ...] = ("approach", "track", "station", "done")
"""Phases of a reference, in the order a ``Mission`` goes through them."""


@dataclass(frozen=True)
class Reference:
    """Desired end-effector motion at one instant.

    Attributes
    ----------
    xi_d : ndarray, shape (3,)
        Desired position [m], ENU.
    xi_d_dot : ndarray, shape (3,)
        Desired velocity [m/s].
    xi_d_ddot : ndarray, shape (3,)
        Desired acceleration [m/s^2].
    phase : str
        One of ``PHASES``. Bare trajectories always return ``"track"``.

    The arrays are copied to float64 and made read-only.
    """

    xi_d: FloatArray
    xi_d_dot: FloatArray
    xi_d_ddot: FloatArray
    phase: str = "track"

    def __post_init__(self) -> None:
        for name in ("xi_d", "xi_d_dot", "xi_d_ddot"):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != (3,):
                raise ValueError(f"{name}: must have shape (3,), got {a.shape}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        if self.phase not in PHASES:
            raise ValueError(f"phase: unknown {self.phase!r}, allowed: {', '.join(PHASES)}")

    @classmethod
    def owning(cls, xi_d: FloatArray, xi_d_dot: FloatArray, xi_d_ddot: FloatArray, phase: str) -> Reference:
        """A reference that takes ``xi_d``, ``xi_d_dot``, ``xi_d_ddot`` as they are (no copy), made read-only.

        For a trajectory's own freshly computed float64 arrays of shape (3,) [m, m/s, m/s^2] (once a
        control cycle: the copies and checks of the constructor cost more than the sample itself); the
        checks run only on what is cheap to check (the shapes and the phase). Anything else: the constructor.

        Parameters
        ----------
        xi_d, xi_d_dot, xi_d_ddot : ndarray, shape (3,)
            Desired position [m], velocity [m/s], acceleration [m/s^2], ENU; float64 arrays that own
            their data are taken as they are, anything else is copied.
        phase : str
            One of ``PHASES``.

        Returns
        -------
        Reference
        """
        if xi_d.shape != (3,) or xi_d_dot.shape != (3,) or xi_d_ddot.shape != (3,) or phase not in PHASES:
            return cls(xi_d, xi_d_dot, xi_d_ddot, phase)
        ref = object.__new__(cls)
        setattr_ = object.__setattr__
        for name, a in (("xi_d", xi_d), ("xi_d_dot", xi_d_dot), ("xi_d_ddot", xi_d_ddot)):
            if a.base is not None or a.dtype != _FLOAT64:  # a view, or not float64: a copy, as the constructor
                a = np.array(a, dtype=float)
            a.setflags(write=False)
            setattr_(ref, name, a)
        setattr_(ref, "phase", phase)
        return ref


@dataclass(frozen=True)
class ReferenceTable:
    """References at many instants, one row per instant (``Trajectory.sample_many``).

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times [s].
    xi_d, xi_d_dot, xi_d_ddot : ndarray, shape (N, 3)
        Desired position [m], velocity [m/s], acceleration [m/s^2], ENU; read-only.
    phase : tuple of str, length N
        One of ``PHASES`` per row.
    """

    t: FloatArray
    xi_d: FloatArray
    xi_d_dot: FloatArray
    xi_d_ddot: FloatArray
    phase: tuple[str, ...]

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("t", "xi_d", "xi_d_dot", "xi_d_ddot"):
            a = np.array(getattr(self, name), dtype=float)
            if a.shape != ((n,) if name == "t" else (n, 3)):
                raise ValueError(f"{name}: must have shape ({n}, 3), got {a.shape}")
            a.flags.writeable = False
            object.__setattr__(self, name, a)
        object.__setattr__(self, "phase", tuple(self.phase))
        if len(self.phase) != n or not set(self.phase) <= set(PHASES):
            raise ValueError(f"phase: must be {n} of {', '.join(PHASES)}")

    @classmethod
    def from_references(cls, t: FloatArray, refs: list[Reference]) -> ReferenceTable:
        """Stack single samples into a table.

        Parameters
        ----------
        t : ndarray, shape (N,)
            Sample times [s].
        refs : list of Reference, length N
            ``refs[k]`` taken at ``t[k]``.

        Returns
        -------
        ReferenceTable
        """

        def stack(name: str) -> FloatArray:
            return np.array([getattr(r, name) for r in refs]).reshape(len(refs), 3)

        return cls(t, stack("xi_d"), stack("xi_d_dot"), stack("xi_d_ddot"), tuple(r.phase for r in refs))

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, k: int) -> Reference:
        """Row ``k`` as a :class:`Reference`."""
        return Reference(self.xi_d[k], self.xi_d_dot[k], self.xi_d_ddot[k], self.phase[k])


class Trajectory(ABC):
    """A reference defined on ``0 <= t <= duration``.

    Attributes
    ----------
    duration : float
        Length of the trajectory [s]; ``math.inf`` for an endless one.
        ``sample`` is defined outside ``[0, duration]`` too (the formula is
        simply evaluated); ``Mission`` decides what happens at the end.
    """

    duration: float

    @abstractmethod
    def sample(self, t: float) -> Reference:
        """Reference at time ``t`` since the start of the trajectory.

        Parameters
        ----------
        t : float
            Time since the start [s].

        Returns
        -------
        Reference
            Position [m], velocity [m/s], acceleration [m/s^2], shape (3,) each.
        """

    def sample_many(self, t: ArrayLike) -> ReferenceTable:
        """``sample`` at every time of ``t``, as one table (e.g. a whole run's reference ahead of it).

        Row ``k`` equals ``sample(t[k])`` (to rounding, 1e-12; the trajectories here give the same
        bits). This generic version loops over ``sample``; trajectories with a closed form evaluate
        it vectorised.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times since the start [s].

        Returns
        -------
        ReferenceTable
        """
        tt = np.asarray(t, dtype=float).reshape(-1)
        return ReferenceTable.from_references(tt, [self.sample(float(x)) for x in tt])


# ----------------------------------------------------------------- value checks
# Each check takes (name, value) and returns the converted value or raises
# ValueError("<name>: ...").  Used by the dataclasses' __post_init__.


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, Real):
        raise ValueError(f"{name}: must be a number, got {type(value).__name__} {value!r}")
    x = float(value)
    if math.isnan(x):
        raise ValueError(f"{name}: must be a number, got nan")
    return x


def finite(name: str, value: Any) -> float:
    """Any finite real number.

    Parameters
    ----------
    name : str
        Field name, for the error message.
    value : object
        Should be a finite real number (not a bool).
    """
    x = _number(name, value)
    if not math.isfinite(x):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return x


def positive(name: str, value: Any) -> float:
    """A finite number > 0.

    Parameters
    ----------
    name : str
        Field name, for the error message.
    value : object
        Should be a finite real number > 0.
    """
    x = finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name}: must be > 0, got {value!r}")
    return x


def non_negative(name: str, value: Any) -> float:
    """A finite number >= 0.

    Parameters
    ----------
    name : str
        Field name, for the error message.
    value : object
        Should be a finite real number >= 0.
    """
    x = finite(name, value)
    if x < 0.0:
        raise ValueError(f"{name}: must be >= 0, got {value!r}")
    return x


def duration(name: str, value: Any) -> float:
    """A time span > 0 [s]; ``inf`` allowed (endless).

    Parameters
    ----------
    name : str
        Field name, for the error message.
    value : object
        Should be a number of seconds > 0, or ``inf``.
    """
    x = _number(name, value)
    if x <= 0.0:
        raise ValueError(f"{name}: must be > 0 (inf allowed), got {value!r}")
    return x


def vec3(name: str, value: Any) -> tuple[float, float, float]:
    """A sequence of 3 finite numbers, returned as a tuple of floats.

    Parameters
    ----------
    name : str
        Field name, for the error message.
    value : object
        Should be a list or tuple of 3 finite numbers (not a string).
    """
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ValueError(f"{name}: must be a list of 3 numbers, got {type(value).__name__} {value!r}")
    if len(value) != 3:
        raise ValueError(f"{name}: must be a list of 3 numbers, got {len(value)} items")
    return tuple(finite(f"{name}[{i}]", v) for i, v in enumerate(value))  # type: ignore[return-value]


def validate(obj: object, **checks: Callable[[str, Any], Any]) -> None:
    """Apply ``checks[field](field, value)`` to the fields of a frozen dataclass, in place.

    Parameters
    ----------
    obj : object
        The frozen dataclass instance (from its ``__post_init__``).
    **checks : callable
        ``field=check``: each check (``finite``, ``positive``, ...) returns the
        normalised value or raises ``ValueError``.
    """
    for name, check in checks.items():
        object.__setattr__(obj, name, check(name, getattr(obj, name)))
