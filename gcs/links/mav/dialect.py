"""The MAVLink dialect of the ground side: pymavlink's ardupilotmega (a superset of common),
MAVLink 2."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["mavlink"]
