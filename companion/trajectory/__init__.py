"""End-effector reference trajectories with analytic derivatives (pure numpy).

Frame: ENU inertial (x east, y north, z up), SI units.

- ``Reference``: one sample (``xi_d``, ``xi_d_dot``, ``xi_d_ddot``, ``phase``).
- ``Trajectory``: the interface, ``sample(t) -> Reference`` and ``duration``;
  ``sample_many(t_array) -> ReferenceTable`` (vectorised where there is a closed form).
- ``Lemniscate`` (the paper's figure), ``Helix``, ``Station``, ``Multisine``
  (identification flights): trajectories.
- ``Mission``: approach -> track -> station -> done, in absolute time.
- ``make_trajectory``, ``make_mission``: construction from config dicts.
"""

from companion.trajectory.base import PHASES, Reference, ReferenceTable, Trajectory
from companion.trajectory.config import KINDS, make_mission, make_trajectory
from companion.trajectory.helix import Helix
from companion.trajectory.lemniscate import Lemniscate
from companion.trajectory.mission import Mission
from companion.trajectory.multisine import Multisine
from companion.trajectory.station import Station

__all__ = [
    "KINDS",
    "PHASES",
    "Helix",
    "Lemniscate",
    "Mission",
    "Multisine",
    "Reference",
    "ReferenceTable",
    "Station",
    "Trajectory",
    "make_mission",
    "make_trajectory",
]
