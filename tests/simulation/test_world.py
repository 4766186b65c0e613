"""Simulated car and world: bicycle kinematics, actuator limits, watchdog, obstacle motion, perception."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.frenet import ReferencePath
from common.geometry import box_corners
from common.model import ObjectKind
from common.scenario import Vehicle, load_scenario, parse_scenario
from simulation.config import SimConfig
from simulation.world import ActuatorCommand, CarModel, CarState, MotionKind, World

SCENARIOS = Path(__file__).parents[2] / "scenarios"
VEHICLE = Vehicle()


def scenario(obstacles=(), *, start=None, perception=None, seed=0, waypoints=((0.0, 0.0), (200.0, 0.0))):
    return parse_scenario(
        {
            "format": "fcp-scenario/1",
            "name": "test",
            "reference_path": {"waypoints": [list(w) for w in waypoints]},
            "road": {"right_limit": -2.5, "left_limit": 5.25},
            "ego": {"start": start or {"s": 0.0, "d": 0.0, "heading": 0.0, "speed": 5.0}, "vehicle": {}},
            "obstacles": list(obstacles),
            "perception": perception or {},
            "goal": {"s": 150.0},
            "seed": seed,
        }
    )


def run(car: CarModel, accel: float, steer: float, seconds: float) -> list[CarState]:
    return [car.step(accel, steer, car.config.dt) for _ in range(round(seconds / car.config.dt))]


# -- car model ------------------------------------------------------------------------
def test_straight_at_constant_speed_travels_v_times_t():
    car = CarModel(VEHICLE, CarState(x=1.0, y=2.0, yaw=0.3, speed=5.0))
    st = run(car, 0.0, 0.0, 4.0)[-1]
    assert math.hypot(st.x - 1.0, st.y - 2.0) == pytest.approx(20.0, abs=1e-9)
    assert math.atan2(st.y - 2.0, st.x - 1.0) == pytest.approx(0.3, abs=1e-12)
    assert st.t == pytest.approx(4.0)


@given(steer=st.floats(-0.6, 0.6).filter(lambda d: abs(d) > 0.02), speed=st.floats(0.5, 15.0))
@settings(max_examples=25, deadline=None)
def test_constant_steer_drives_the_centre_of_mass_on_a_circle_of_radius_lr_over_sin_beta(steer, speed):
    beta = math.atan(VEHICLE.lr / VEHICLE.wheelbase * math.tan(steer))
    radius = VEHICLE.lr / math.sin(beta)  # signed: left turns positive
    car = CarModel(VEHICLE, CarState(x=0.0, y=0.0, yaw=0.0, speed=speed, steer=steer))
    centre = np.array([-radius * math.sin(beta), radius * math.cos(beta)])  # left of the velocity ψ+β
    states = [car.step(0.0, steer, 0.05) for _ in range(200)]
    dist = [math.hypot(s.x - centre[0], s.y - centre[1]) for s in states]
    np.testing.assert_allclose(dist, abs(radius), rtol=1e-9)
    yaw_rate = (states[1].yaw - states[0].yaw) / 0.05
    assert yaw_rate == pytest.approx(speed / VEHICLE.lr * math.sin(beta), rel=1e-9)


def test_steering_rate_limit_and_angle_limit():
    car = CarModel(VEHICLE, CarState(x=0.0, y=0.0, yaw=0.0, speed=5.0), SimConfig(steer_rate_max=1.0))
    steer = [s.steer for s in run(car, 0.0, 2.0, 1.0)]
    steps = np.abs(np.diff(np.r_[0.0, steer]))
    assert steps.max() <= 1.0 * 0.01 + 1e-12
    assert steer[19] == pytest.approx(0.2)  # 0.2 s at 1 rad/s
    assert steer[-1] == pytest.approx(VEHICLE.max_steer)  # 2 rad is clipped to max_steer
    back = [s.steer for s in run(car, 0.0, -0.6, 0.5)]
    assert back[-1] == pytest.approx(0.1)


def test_acceleration_is_clipped_and_speed_stays_in_range():
    car = CarModel(VEHICLE, CarState(x=0.0, y=0.0, yaw=0.0, speed=5.0))
    up = run(car, 50.0, 0.0, 1.0)
    assert up[0].accel == pytest.approx(VEHICLE.max_accel)
    assert up[-1].speed == pytest.approx(5.0 + VEHICLE.max_accel * 1.0)
    down = run(car, -50.0, 0.0, 0.5)
    assert down[0].accel == pytest.approx(-VEHICLE.max_decel)
    assert down[-1].speed == pytest.approx(7.0 - VEHICLE.max_decel * 0.5)
    stopped = run(car, -50.0, 0.0, 3.0)
    assert min(s.speed for s in stopped) == 0.0 and stopped[-1].accel == 0.0
    x_stop = stopped[-1].x
    assert run(car, -1.0, 0.0, 1.0)[-1].x == x_stop  # no reversing
    top = run(car, 50.0, 0.0, 20.0)
    assert max(s.speed for s in top) == pytest.approx(VEHICLE.max_speed)


def test_acceleration_lag_is_first_order():
    car = CarModel(VEHICLE, CarState(x=0.0, y=0.0, yaw=0.0, speed=5.0), SimConfig(accel_time_constant=0.2))
    states = run(car, 1.0, 0.0, 0.2)
    assert states[-1].accel == pytest.approx(1.0 - math.exp(-1.0), rel=1e-9)


# -- world: ego and watchdog --------------------------------------------------------------
def test_ego_starts_at_its_frenet_start_on_a_curved_path():
    sc = load_scenario(SCENARIOS / "curved_road.json")
    start = sc.ego.start.model_copy(update={"s": 45.0, "d": 1.0, "heading": 0.1, "speed": 3.0})
    sc = sc.model_copy(update={"ego": sc.ego.model_copy(update={"start": start})})
    world = World(sc)
    ego = world.ego_state()
    np.testing.assert_allclose([ego.x, ego.y], world.ref.to_cartesian(45.0, 1.0), atol=1e-12)
    assert ego.yaw == pytest.approx(float(world.ref.map_yaw(0.1, 45.0)))
    assert ego.speed == 3.0 and ego.stamp == 0.0


def test_watchdog_brakes_to_a_stop_after_the_timeout_and_not_before():
    world = World(scenario())
    world.step(0.0, ActuatorCommand(accel=0.0, steer=0.05, speed_target=5.0))
    speeds = []
    for _ in range(10):
        world.step(0.05)
        speeds.append(world.ego_state().speed)
    steer_held = world.ego_state().steer
    assert speeds[:5] == pytest.approx([5.0] * 5)  # up to 0.25 s (the watchdog timeout): still the last command
    assert world.watchdog_active
    # the sub-step starting at exactly 0.25 s still has the command; braking from 0.26 s
    assert speeds[5] == pytest.approx(5.0 - VEHICLE.max_decel * 0.04)
    assert steer_held == pytest.approx(0.05)
    world.step(3.0)
    ego = world.ego_state()
    assert ego.speed == 0.0 and ego.steer == pytest.approx(steer_held)
    world.step(0.1, ActuatorCommand(accel=1.0, steer=0.0, speed_target=5.0))
    assert not world.watchdog_active and world.ego_state().speed == pytest.approx(0.1)


def test_watchdog_uses_the_callers_clock():
    world = World(scenario())
    world.step(0.1, ActuatorCommand(accel=0.0, steer=0.0, speed_target=5.0), now=100.0)
    world.step(0.1, None, now=100.1)
    assert world.ego_state().speed == pytest.approx(5.0)
    world.step(0.1, None, now=100.5)  # the bridge was late: the command is 0.5 s old
    assert world.ego_state().speed == pytest.approx(5.0 - VEHICLE.max_decel * 0.1)
    assert world.t == pytest.approx(0.3)


def test_without_any_command_the_car_brakes():
    world = World(scenario())
    world.step(0.1)
    assert world.ego_state().speed == pytest.approx(5.0 - VEHICLE.max_decel * 0.1)


# -- world: obstacles -------------------------------------------------------------------
def test_frenet_and_pose_placement_match_the_reference_path():
    sc = load_scenario(SCENARIOS / "curved_road.json")
    world = World(sc)
    ref = world.ref
    by_id = {o.id: o for o in world.true_obstacles()}
    for o in sc.obstacles:
        true = by_id[o.id]
        np.testing.assert_allclose([true.x, true.y], ref.to_cartesian(o.frenet.s, o.frenet.d), atol=1e-12)
    parked = by_id["parked_curve"]
    assert parked.yaw == pytest.approx(float(ref.map_yaw(0.0, 52.0)))
    assert parked.motion is MotionKind.STATIC and parked.speed == 0.0
    posed = World(scenario([{"id": "p", "kind": "vehicle", "pose": {"x": 30.0, "y": -1.0, "yaw": 0.2}}]))
    (p,) = posed.true_obstacles()
    assert (p.x, p.y, p.yaw, p.length, p.width) == pytest.approx((30.0, -1.0, 0.2, 4.5, 1.8), abs=1e-12)


def test_footprint_is_the_true_box():
    pose = {"x": 10.0, "y": 2.0, "yaw": math.pi / 2}
    sc = scenario([{"id": "v", "kind": "vehicle", "pose": pose, "length": 4.0, "width": 2.0}])
    (v,) = World(sc).true_obstacles()
    np.testing.assert_allclose(sorted(map(tuple, np.round(v.footprint, 12))), [(9.0, 0.0), (9.0, 4.0), (11.0, 0.0), (11.0, 4.0)],
                               atol=1e-12)
    np.testing.assert_allclose(box_corners(0.0, 0.0, 0.0, 2.0, 1.0).mean(axis=0), [0.0, 0.0], atol=1e-15)


def test_follow_lane_oncoming_car_moves_towards_decreasing_s_at_its_speed_keeping_d():
    sc = scenario([{"id": "onc", "kind": "vehicle", "frenet": {"s": 80.0, "d": 3.5, "heading": 3.14159},
                    "motion": {"type": "follow_lane", "speed": 7.0}}])
    world = World(sc)
    for _ in range(20):
        world.step(0.1, ActuatorCommand(0.0, 0.0, 5.0))
    (onc,) = world.true_obstacles()
    s, d = world.ref.to_frenet(np.array([onc.x, onc.y]))
    assert float(s) == pytest.approx(80.0 - 7.0 * 2.0, abs=1e-6)
    assert float(d) == pytest.approx(3.5, abs=1e-9)
    assert onc.yaw == pytest.approx(math.pi) or onc.yaw == pytest.approx(-math.pi)


def test_follow_lane_on_a_curve_keeps_d_and_moves_at_its_speed():
    sc = load_scenario(SCENARIOS / "curved_road.json")
    onc = sc.obstacles[1].model_copy(update={"frenet": sc.obstacles[1].frenet.model_copy(update={"s": 60.0})})
    world = World(sc.model_copy(update={"obstacles": [onc]}))
    prev = world.true_obstacles()[0]
    for _ in range(30):
        world.step(0.1)
        now = world.true_obstacles()[0]
        s, d = world.ref.to_frenet(np.array([now.x, now.y]))
        assert float(d) == pytest.approx(3.5, abs=1e-6)
        assert math.hypot(now.x - prev.x, now.y - prev.y) == pytest.approx(0.4, rel=1e-3)
        assert now.yaw == pytest.approx(float(world.ref.map_yaw(math.pi, float(s))), abs=1e-6)
        prev = now
    assert float(s) < 60.0


def test_constant_velocity_pedestrian_walks_along_its_heading():
    sc = load_scenario(SCENARIOS / "pedestrians.json")
    world = World(sc)
    walker0 = next(o for o in world.true_obstacles() if o.id == "ped_walker")
    for _ in range(100):
        world.step(0.1)
    walker = next(o for o in world.true_obstacles() if o.id == "ped_walker")
    assert walker.motion is MotionKind.CONSTANT_VELOCITY
    expected = np.array([walker0.x, walker0.y]) + 0.3 * 10.0 * np.array([math.cos(walker0.yaw), math.sin(walker0.yaw)])
    np.testing.assert_allclose([walker.x, walker.y], expected, atol=1e-9)
    _s, d = world.ref.to_frenet(np.array([walker.x, walker.y]))
    assert float(d) == pytest.approx(2.0, abs=1e-3)  # started at d = 5, heading −π/2 relative to the path


# -- perception ---------------------------------------------------------------------------
def test_perception_range_filter():
    obs = [
        {"id": "near", "kind": "vehicle", "frenet": {"s": 30.0, "d": 0.0}},
        {"id": "far", "kind": "vehicle", "frenet": {"s": 70.0, "d": 0.0}},
        {"id": "ped", "kind": "pedestrian", "frenet": {"s": 49.0, "d": 3.0}},
    ]
    world = World(scenario(obs, perception={"range": 50.0}))
    seen = world.perceive()
    assert [o.id for o in seen] == ["near", "ped"]
    assert seen[1].kind is ObjectKind.PEDESTRIAN and (seen[1].length, seen[1].width) == (0.5, 0.5)
    for _ in range(60):  # the ego drives 30 m: "far" comes within 50 m
        world.step(0.1, ActuatorCommand(0.0, 0.0, 5.0))
    assert {o.id for o in world.perceive()} == {"near", "far", "ped"}


def test_perception_is_exact_when_noise_is_zero():
    obs = [{"id": "a", "kind": "vehicle", "frenet": {"s": 30.0, "d": 1.0, "heading": 0.2}}]
    world = World(scenario(obs))
    (a,) = world.perceive()
    (true,) = world.true_obstacles()
    assert (a.x, a.y, a.yaw, a.speed) == (true.x, true.y, true.yaw, true.speed)


def test_perception_noise_is_deterministic_per_seed():
    obs = [{"id": f"p{i}", "kind": "pedestrian", "frenet": {"s": 10.0 + i, "d": 3.0}} for i in range(20)]
    noisy = {"position_noise_std": 0.2, "heading_noise_std": 0.05}
    sc = scenario(obs, perception=noisy, seed=7)

    def xs(world):
        return np.array([[o.x, o.y, o.yaw] for o in world.perceive()])

    a, b = xs(World(sc)), xs(World(sc, seed=7))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, xs(World(sc, seed=8)))
    true = np.array([[o.x, o.y, o.yaw] for o in World(sc).true_obstacles()])
    err = a - true
    assert 0.1 < np.std(err[:, :2]) < 0.3 and 0.02 < np.std(err[:, 2]) < 0.08
    # an explicit generator gives the same draws as a world seeded alike
    np.testing.assert_array_equal(
        np.array([[o.x, o.y, o.yaw] for o in World(sc, seed=1).perceive(np.random.default_rng(7))]), a
    )


def test_ego_state_and_time_advance_together():
    world = World(scenario())
    world.step(0.25, ActuatorCommand(accel=1.0, steer=0.0, speed_target=6.0))
    ego = world.ego_state()
    assert world.t == pytest.approx(0.25) and ego.stamp == pytest.approx(0.25)
    assert ego.x == pytest.approx(5.0 * 0.25 + 0.5 * 0.25**2) and ego.accel == pytest.approx(1.0)
    assert isinstance(world.ref, ReferencePath)


def _v2(data):
    return parse_scenario({**data.model_dump(), "format": "fcp-scenario/2"})


def test_a_trajectory_obstacle_moves_as_given_and_leaves_after_its_last_state():
    states = [{"t": 1.0, "x": 60.0, "y": 3.5, "yaw": 0.0, "speed": 4.0},
              {"t": 3.0, "x": 68.0, "y": 3.5, "yaw": 0.5, "speed": 6.0}]
    sc = _v2(scenario())
    sc = parse_scenario({**sc.model_dump(), "obstacles": [
        {"id": "given", "kind": "vehicle", "pose": {"x": 0.0, "y": 0.0}, "motion": {"type": "trajectory", "states": states}}]})
    world = World(sc)
    assert world.true_obstacles() == [] and world.perceive(noise=False) == []  # not yet in the scene
    world.step(1.0)
    (o,) = world.true_obstacles()
    assert (o.x, o.y, o.speed, o.motion) == (60.0, 3.5, 4.0, MotionKind.TRAJECTORY)
    world.step(1.0)
    (o,) = world.true_obstacles()
    assert (o.x, o.yaw, o.speed) == (pytest.approx(64.0), pytest.approx(0.25), pytest.approx(5.0))
    assert [p.id for p in world.perceive(noise=False)] == ["given"]
    world.step(1.0)
    assert world.true_obstacles()[0].x == pytest.approx(68.0)
    world.step(0.5)
    assert world.true_obstacles() == []  # gone after its last state, as CommonRoad's obstacles are


def test_a_trajectory_obstacle_that_does_not_vanish_stays_at_its_last_state():
    states = [{"t": 0.0, "x": 60.0, "y": 3.5, "yaw": 0.0}, {"t": 1.0, "x": 61.0, "y": 3.5, "yaw": 0.0}]
    sc = _v2(scenario())
    sc = parse_scenario({**sc.model_dump(), "obstacles": [
        {"id": "p", "kind": "pedestrian", "pose": {"x": 0.0, "y": 0.0},
         "motion": {"type": "trajectory", "states": states, "vanish": False}}]})
    world = World(sc)
    assert world.true_obstacles()[0].x == 60.0
    world.step(5.0)
    assert world.true_obstacles()[0].x == pytest.approx(61.0)
    assert world.true_obstacles()[0].kind is ObjectKind.PEDESTRIAN


def test_a_car_with_a_physical_braking_limit_brakes_to_it_and_no_further():
    physical = VEHICLE.model_copy(update={"physical_decel": VEHICLE.max_decel + 3.0})
    car = CarModel(physical, CarState(x=0.0, y=0.0, yaw=0.0, speed=10.0))
    assert run(car, -50.0, 0.0, 0.2)[0].accel == pytest.approx(-(VEHICLE.max_decel + 3.0))
    assert physical.brake_limit == VEHICLE.max_decel + 3.0 and VEHICLE.brake_limit == VEHICLE.max_decel
