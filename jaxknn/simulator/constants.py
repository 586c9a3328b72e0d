"""The controller's constants (simulator.md; the original's names in comments) and options.

The options are typed: ``Order``, ``Precision`` and ``AntiStall`` are ``Literal`` types whose
values (``ORDERS``, ``PRECISIONS``, ``ANTI_STALL``) a CLI can offer as its choices.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

__all__ = [
    "Order",
    "Precision",
    "AntiStall",
    "ORDERS",
    "PRECISIONS",
    "ANTI_STALL",
    "BATCH",
    "GENERATOR_VERSION",
    "DT",
    "N_STEPS",
    "LABEL_TOL",
    "neighbour_radius",
    "check_order",
    "check_precision",
    "check_anti_stall",
]

GENERATOR_VERSION = "0.3.0"  # 0.2.0: the original's update order by default; 0.3.0: float64
# by default, the native engine

Order = Literal["sequential", "synchronous"]
Precision = Literal["float32", "float64"]
AntiStall = Literal["original", "second_joint"]
ORDERS: tuple[Order, ...] = get_args(Order)
PRECISIONS: tuple[Precision, ...] = get_args(Precision)
ANTI_STALL: tuple[AntiStall, ...] = get_args(AntiStall)
BATCH: dict[Order, int] = {"sequential": 256, "synchronous": 32}  # simulate_to_file's default

DT = 0.25  # s, time step
N_STEPS = 208  # updates
VMIN_A = 2 * math.pi * 0.73 / 60  # rad/s, first joint minimum speed
VMAX_A = 2 * math.pi * 2.78 / 60
VMIN_B = 2 * math.pi * 0.98 / 60  # second joint
VMAX_B = 2 * math.pi * 3.75 / 60
A_LIMITS = (-math.pi, math.pi)
B_LIMITS = (-math.pi, math.radians(150.0))
K_ATTR = 0.2  # k11, k21
CONST_ATTRACTIVE = 1.8  # CONST_ATTRACTIVE_FORCE
ATTR_TOL_A = 0.019  # rad
ATTR_TOL_B = 0.025
K_REP = 0.2  # k13, k23
CSTE_FORCE = 6.2
D2_SQ = 9.0  # (l2w/2 + 1)^2 with the 4 mm beta arm width
Z_ON = 7.5  # STATUS_ON_ZONE_INFLUENCE, mm
Z_OFF = 3.5  # STATUS_OFF_ZONE_INFLUENCE (neighbour arrived and attracted)
GUARD_FLOOR = 0.01  # mm^2, floor of delta^2 - 1
STALL_SPEED = 0.08  # LIMITE_FOR_NOISE, rad/s
STALL_FAR = 0.05  # rad, second joint error above which anti-stall acts
MEAN_WINDOW = 6  # wind_time
ARRIVE_IN = 0.025  # rad
ARRIVE_OUT = 0.035
STATUS_ZONE = 6.8  # mm
STATUS_MARGIN = 1.0  # CSTE_MARGIN_STATUSZONE
STOP_DEADLOCK = 6.0 + STATUS_ZONE  # CSTE_MARGIN_STATUSZONE_STOPPING_DEADLOCK + STATUSZONE
DEADLOCK_FROM_STEP = 10  # deadlocks looked for when t > 10
REPULSIVE_TARGET_FACTOR = 2.4
LABEL_TOL = 0.08  # rad
CHAIN_DEPTH = 4


def neighbour_radius(l1: float, l2: float) -> float:
    """Radius within which two robots can interact: ``2 (l1 + l2) + Z`` (57.5 mm for MOONS)."""
    return 2.0 * (l1 + l2) + Z_ON


def _check(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, got {value!r}")


def check_order(order: str) -> None:
    """Refuse an ``order`` that is not one of ``ORDERS``."""
    _check("order", order, ORDERS)


def default_precision(order: str, priority_layer: bool) -> Precision:
    """float64 where it runs (the sequential order with the priority layer), else float32."""
    return "float64" if order == "sequential" and priority_layer else "float32"


def check_precision(precision: str) -> None:
    """Refuse a ``precision`` that is not one of ``PRECISIONS``."""
    _check("precision", precision, PRECISIONS)


def check_anti_stall(anti_stall: str) -> None:
    """Refuse an ``anti_stall`` rule that is not one of ``ANTI_STALL``."""
    _check("anti_stall", anti_stall, ANTI_STALL)
