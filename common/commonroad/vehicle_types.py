"""CommonRoad's vehicle types (commonroad-vehicle-models): the ego a converted planning problem drives."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_VEHICLE_TYPE = 2  # BMW 320i, the type of most CommonRoad benchmark ids (KS2, ST2, …)


@dataclass(frozen=True)
class VehicleType:
    """A CommonRoad vehicle type's parameters (commonroad-vehicle-models): sizes [m], limits [rad, m/s, m/s²]."""

    id: int
    name: str
    length: float
    width: float
    lf: float  # centre to front axle a [m]
    lr: float  # centre to rear axle b [m]
    max_steer: float
    steer_rate_max: float
    max_speed: float
    max_accel: float


def vehicle_type(type_id: int) -> VehicleType:
    """Parameters of CommonRoad vehicle type 1 (Ford Escort), 2 (BMW 320i), 3 (VW Vanagon) or 4 (truck)."""
    from vehiclemodels import parameters_vehicle1, parameters_vehicle2, parameters_vehicle3, parameters_vehicle4

    makers = {1: ("FORD_ESCORT", parameters_vehicle1.parameters_vehicle1),
              2: ("BMW_320i", parameters_vehicle2.parameters_vehicle2),
              3: ("VW_VANAGON", parameters_vehicle3.parameters_vehicle3),
              4: ("SEMI_TRAILER_TRUCK", parameters_vehicle4.parameters_vehicle4)}
    if type_id not in makers:
        raise ValueError(f"vehicle type {type_id}: CommonRoad has types 1 to 4")
    name, make = makers[type_id]
    p = make()
    return VehicleType(id=type_id, name=name, length=float(p.l), width=float(p.w), lf=float(p.a), lr=float(p.b),
                       max_steer=float(p.steering.max), steer_rate_max=float(p.steering.v_max),
                       max_speed=float(p.longitudinal.v_max), max_accel=float(p.longitudinal.a_max))
