"""Closed-loop validation in MuJoCo, the disturbances, and how the service asks for them."""

import httpx
import mujoco
import numpy as np
import pytest

from planners.control.decomposition import DecompositionController
from planners.control.direct import DirectController
from planners.control.mpc import CLOSED_LOOP, MpcController, tracking_policy
from planners.geometry.polyline import Polyline
from planners.geometry.world import World
from planners.robot.body import ROLLERS, Robot
from sim.closed_loop import closed_loop
from sim.disturbance import Payload, Push, Slip, WheelNoise
from sim.model import compiled
from sim.validate import validate

ROBOT = Robot()
OPEN = World((-1.0, -2.0), (4.0, 2.0))
PATH = Polyline(np.array([(0.0, 0.0), (1.5, 0.0), (2.5, 0.6)]))
PUSH = Push(impulse_ns=60.0, at_s=1.0)  # to the robot's left, 0.1 s, 1 s into the motion


@pytest.fixture(scope="module")
def mpc_motion():
    return MpcController().motion(PATH, ROBOT, OPEN)


def test_closed_loop_mpc_recovers_from_a_push_that_open_loop_replay_does_not(mpc_motion):
    replayed = validate(mpc_motion.schedule, OPEN, ROBOT, PATH, disturbance=PUSH)
    staircase = DecompositionController("auto", ROBOT.max_wheel_speed).motion(PATH, ROBOT, OPEN)
    stairs = validate(staircase.schedule, OPEN, ROBOT, PATH, disturbance=PUSH)
    closed = closed_loop(mpc_motion.feedback(), mpc_motion.schedule, OPEN, ROBOT, PATH,
                         disturbance=PUSH)
    assert replayed.final_position_error_m > 0.05 and not replayed.passed
    assert stairs.final_position_error_m > 0.05
    assert closed.final_position_error_m < 0.01 and closed.passed, closed.failures
    assert closed.mode == "closed_loop" and replayed.mode == "open_loop"
    # the commands it sent are not the plan: it steered against the push
    applied = closed.applied
    assert applied is not None and not np.array_equal(applied.speeds[:len(mpc_motion.schedule
                                                                           .speeds)],
                                                      mpc_motion.schedule.speeds)
    assert np.max(np.abs(applied.speeds)) <= ROBOT.max_wheel_speed * (1 + 1e-6)
    assert closed.disturbance == {"kind": "push", "impulse_ns": 60.0, "at_s": 1.0,
                                  "direction_deg": 90.0, "duration_s": 0.1}


def test_undisturbed_closed_loop_ends_where_open_loop_does(mpc_motion):
    closed = closed_loop(mpc_motion.feedback(), mpc_motion.schedule, OPEN, ROBOT, PATH)
    assert closed.passed and closed.final_position_error_m < 0.005
    assert closed.applied.duration <= mpc_motion.schedule.duration + 3.0 + 1e-9


def test_lower_grip_and_payload_change_a_copy_of_the_model_only():
    model = compiled(ROBOT, OPEN)
    floor = model.geom("floor").id
    rollers = np.flatnonzero(model.geom_contype & model.geom_conaffinity[floor])
    slippery = Slip(0.3).model(model)
    assert np.allclose(slippery.geom_friction[rollers, 0], 0.3 * model.geom_friction[rollers, 0])
    assert slippery.geom_friction[floor, 0] == pytest.approx(0.3 * model.geom_friction[floor, 0])
    assert model.geom_friction[floor, 0] == 1.0  # the cached model is untouched
    chassis = model.body("chassis").id
    loaded = Payload(10.0).model(model)
    assert loaded.body_mass[chassis] == pytest.approx(model.body_mass[chassis] + 10.0)
    data = mujoco.MjData(loaded)
    mujoco.mj_forward(loaded, data)  # the copy simulates
    assert len(rollers) == 4 * ROLLERS  # what the floor touches: the rollers, all of them


def test_wheel_noise_is_seeded_and_a_push_acts_only_in_its_window():
    noise = WheelNoise(std_rad_s=1.0, seed=7)
    assert np.array_equal(noise.noise(0.31), WheelNoise(std_rad_s=1.0, seed=7).noise(0.33))
    assert not np.array_equal(noise.noise(0.31), WheelNoise(std_rad_s=1.0, seed=8).noise(0.31))
    assert not np.array_equal(noise.noise(0.31), noise.noise(0.36))
    assert PUSH.force(0.99, 0.0) is None and PUSH.force(1.1, 0.0) is None
    assert PUSH.force(1.0, 0.0) == pytest.approx([0.0, 600.0, 0.0], abs=1e-9)


SMALL = {"start": {"x": 0.0, "y": 0.0}, "goal": {"x": 0.6, "y": 0.2}, "clearance": 0.1}


@pytest.mark.parametrize("change,field", [
    ({"validation": {"disturbance": {"kind": "earthquake"}}}, "validation.disturbance.kind"),
    ({"validation": {"disturbance": {"kind": "push", "impulse_ns": -1, "at_s": 1}}},
     "validation.disturbance.push.impulse_ns"),
    ({"validation": {"disturbance": {"kind": "push", "impulse_ns": 5}}},
     "validation.disturbance.push.at_s"),
    ({"validation": {"disturbance": {"kind": "slip", "friction_scale": 2.0}}},
     "validation.disturbance.slip.friction_scale"),
    ({"validation": {"disturbance": {"kind": "payload", "mass_kg": 41}}},
     "validation.disturbance.payload.mass_kg"),
    ({"validation": {"disturbance": {"kind": "wheel_noise", "std_rad_s": 1, "seed": -1}}},
     "validation.disturbance.wheel_noise.seed"),
    ({"validation": {"mode": "sideways"}}, "validation.mode"),
    ({"mpc": {"speed_fraction": 1.5}}, "mpc.speed_fraction"),
    ({"mpc": {"reference": "paper"}}, "mpc.reference"),
    ({"validation": {"mode": "closed_loop"}, "controllers": ["direct", "mpc"]},
     "validation.mode"),
])
def test_a_bad_validation_or_mpc_request_is_422_naming_the_field(url, change, field):
    reply = httpx.post(f"{url}/v1/plans", json=SMALL | change, timeout=120)
    assert reply.status_code == 422, reply.text
    assert reply.headers["content-type"] == "application/problem+json"
    assert field in [e["field"] for e in reply.json()["errors"]]


def test_validation_mode_and_the_mpc_fraction_are_reported_per_controller(url):
    body = SMALL | {"mpc": {"speed_fraction": 0.8},
                    "validation": {"disturbance": {"kind": "wheel_noise", "std_rad_s": 0.5}}}
    reply = httpx.post(f"{url}/v1/plans", json=body, timeout=120)
    assert reply.status_code == 200, reply.text
    controllers = reply.json()["controllers"]
    modes = {name: c["validation"]["mode"] for name, c in controllers.items()}
    assert modes == {"decomposition": "open_loop", "direct": "open_loop", "mpc": "closed_loop"}
    mpc = controllers["mpc"]
    assert mpc["metrics"]["mpc"]["speed_fraction"] == 0.8
    assert mpc["metrics"]["mpc"]["reference"] == "direct"
    applied = mpc["validation"]["applied_commands"]
    assert applied["wheel_order"] == mpc["wheel_schedule"]["wheel_order"]
    assert applied["intervals"] != mpc["wheel_schedule"]["intervals"]  # fed back, not replayed
    assert controllers["direct"]["validation"]["applied_commands"] is None
    for c in controllers.values():
        assert c["validation"]["disturbance"]["kind"] == "wheel_noise"
    replay = httpx.post(f"{url}/v1/plans", json=SMALL | {
        "controllers": ["mpc"], "validation": {"mode": "open_loop"}}, timeout=120).json()
    assert replay["controllers"]["mpc"]["validation"]["mode"] == "open_loop"
    assert replay["controllers"]["mpc"]["validation"]["applied_commands"] is None
    assert replay["controllers"]["mpc"]["metrics"]["mpc"]["speed_fraction"] == 0.95


def test_a_feedback_policy_is_built_from_a_motion_alone():
    """What a process that holds only an order (a Motion, no request) needs: the MPC tracking
    that motion, here direct's, in MuJoCo. (At the motion's own pace it has no headroom
    left for feedback: the service's MPC tracks a slowed reference.)"""
    motion = DirectController().motion(PATH, ROBOT, OPEN)
    assert motion.feedback is None  # direct has no feedback of its own
    tracked = closed_loop(tracking_policy(motion, ROBOT, **CLOSED_LOOP), motion.schedule, OPEN,
                          ROBOT, PATH)
    assert tracked.mode == "closed_loop" and tracked.passed, tracked.failures
    assert tracked.final_position_error_m < 0.005
    assert tracked.applied is not None and tracked.applied.duration >= motion.schedule.duration


def test_a_reference_over_a_minute_long_is_tracked_to_its_goal():
    """The MPC stops by the clock it is given, not by counting its calls: MuJoCo holds each
    50 ms command for 12 steps of 4 ms, so 1900 calls (its old cap for a 92 s reference)
    ended 0.8 s before the reference did, the robot at speed and 0.23 m short."""
    fast = Robot(max_wheel_speed=8.0)
    leg = Polyline(np.array([(0.0, 0.0), (35.0, 0.0)]))
    floor = World((-1.0, -2.0), (36.0, 2.0))
    motion = MpcController().motion(leg, fast, floor)
    assert motion.schedule.duration > 72.0
    closed = closed_loop(motion.feedback(), motion.schedule, floor, fast, leg)
    assert closed.final_position_error_m < 0.005, closed.failures
    assert closed.passed, closed.failures
