"""Physically sensible magnitudes of float fields, by the unit suffix of the field's name.

Every pydantic model of an input file (:mod:`gcs.config`, :mod:`gcs.planner_params`) passes its
floats through :func:`check_physical`.
"""

from __future__ import annotations

from typing import Any

# Physically sensible magnitudes by unit suffix of the field name (longest suffix first);
# fields with tighter limits say so in their own Field(...).  A value outside is a typo or an
# attack, never a flight: 10 km of GPS-less flight, a day of time, 1 km/s.
_UNIT_RANGES: tuple[tuple[str, float, str], ...] = (
    ("_per_rad", 1e6, ""),
    ("_m_s2", 1e3, "m/s^2"),
    ("_m_s", 1e3, "m/s"),
    ("_1_m", 1e3, "1/m"),
    ("_deg", 360.0, "deg"),
    ("_rad", 10.0, "rad"),
    ("_hz", 1e4, "Hz"),
    ("_kg", 1e3, "kg"),
    ("_m", 1e4, "m"),
    ("_s", 1e5, "s"),
    ("_n", 1e5, "N"),
    ("_v", 1e3, "V"),
)
_DEFAULT_RANGE = 1e6


def physical_bound(field_name: str) -> tuple[float, str]:
    """(largest magnitude, unit) a float field named ``field_name`` may hold."""
    for suffix, bound, unit in _UNIT_RANGES:
        if field_name.endswith(suffix):
            return bound, unit
    return _DEFAULT_RANGE, ""


def check_physical(value: Any, field_name: str) -> Any:
    """``value`` unchanged if every float in it (a number, or nested tuples/lists of numbers)
    is within :func:`physical_bound` of its field; ValueError naming the element if not.
    (NaN and infinities are refused earlier: the models set ``allow_inf_nan=False``.)"""
    bound, unit = physical_bound(field_name)

    def walk(v: Any, where: str) -> None:
        if isinstance(v, float) and not abs(v) <= bound:
            at = f"{where} = " if where else ""
            u = f" {unit}" if unit else ""
            raise ValueError(f"{at}{v:g}{u} is not a physical value (|x| <= {bound:g}{u})")
        if isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                walk(x, f"{where}[{i}]")

    walk(value, "")
    return value
