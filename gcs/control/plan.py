"""What the law needs to know about each vehicle's plan, as a Protocol.

``gcs.control`` must not import the scenario package (files, pydantic): anything with these
attributes can be flown, a ``gcs.scenario.VehicleSpec`` or a test's own small class.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import NDArray


class VehiclePlan(Protocol):
    """One vehicle: who it is, which mission it flies (its rank comes from that) and how."""

    @property
    def sysid(self) -> int: ...

    @property
    def mission(self) -> str: ...

    @property
    def cruise_speed_mps(self) -> float: ...

    @property
    def waypoints(self) -> NDArray[np.float64]:
        """(K + 1, 3) ENU metres: the start, then every waypoint; the last is the target."""
        ...
