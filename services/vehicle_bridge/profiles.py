"""Named vehicle profiles: the geometry and limits of a real car, as the bridge reports them.

MuSHR (prl-mushr, the 1/10-scale car of the paper's hardware run). Values and where they come from:

- wheelbase ℓf + ℓr = 0.30 m: MuSHR's kinematic model uses `car_length: 0.33`
  (mushr_base/config/car_kinematics.yaml), the VESC configs say `wheelbase: .25` / `.225`
  (mushr_sim/config/vesc.yaml, mushr_base/config/racecar-uw/vesc.yaml, "about 25cm"); 0.30 m
  lies between them, with the centre of mass midway between the axles (ℓf = ℓr = 0.15 m).
- steering |δ| ≤ 0.34 rad: the joystick's full scale (mushr_base/config/joy_teleop.yaml,
  `scale: 0.34`, "±20 degrees"); servo rate 3.2 rad/s (`max_servo_speed`, vesc.yaml).
- speed: the stock car drives about 1 m/s (cruise 0.8 m/s here); 1.5 m/s is the highest speed
  MuSHR's own receding-horizon controller asks for (mushr_rhc `trajgen/desired_speed: 1.5`).
- acceleration: the VESC throttle smoother limits it to 2.5 m/s² (`max_acceleration`); 2.0 m/s²
  up, 2.5 m/s² braking.
- body 0.44 m × 0.27 m: the chassis with bumpers and wheels (car_kinematics.yaml gives
  `car_width: 0.25` for the track), so footprints are conservative.
- poses: MuSHR's `base_link` (what the particle filter's inferred_pose and the sim's car_pose
  give) sits on the rear axle; the planner's reference point is the centre of mass, ℓr ahead.

`scenarios/mushr_track.json` uses exactly this vehicle (tests/services/vehicle_bridge/test_profiles.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from common.scenario import Vehicle


@dataclass(frozen=True)
class VehicleProfile:
    """A real car: its `Vehicle` (limits, geometry), the speed it is driven at, its pose frame."""

    name: str
    vehicle: Vehicle
    cruise_speed: float  # [m/s] the stock car's usual speed
    pose_to_com: float  # [m] from the origin of its pose frame forward to the centre of mass
    steer_rate_max: float  # [rad/s] steering servo rate limit
    source: str  # where the numbers come from


MUSHR = VehicleProfile(
    name="mushr",
    vehicle=Vehicle(length=0.44, width=0.27, lf=0.15, lr=0.15, max_steer=0.34, max_speed=1.5,
                    max_accel=2.0, max_decel=2.5),
    cruise_speed=0.8,
    pose_to_com=0.15,
    steer_rate_max=3.2,
    source="prl-mushr mushr_base car_kinematics.yaml, vesc.yaml, joy_teleop.yaml; mushr_rhc trajgen",
)

PROFILES: dict[str, VehicleProfile] = {MUSHR.name: MUSHR}


def profile(name: str) -> VehicleProfile:
    """The profile called `name`; KeyError listing the known ones otherwise."""
    try:
        return PROFILES[name]
    except KeyError:
        raise KeyError(f"no vehicle profile {name!r} (known: {', '.join(sorted(PROFILES))})") from None
