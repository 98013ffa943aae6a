"""The sim vehicle's half of the MAVLink protocol: PX4's mode rules, the 2 Hz rule, ignored set-points, ACK codes.

The mode rules are tested on an explicit clock (exact times at the boundaries); the wire behaviour with a
small test sender (pymavlink on ``udpout`` to the vehicle's free ``udpin`` port) playing the companion.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil

from ldvrl_bench.sim.mavlink_vehicle import (
    GEODETIC_ORIGIN,
    ModeRules,
    Setpoint,
    SimVehicle,
    VehicleConfig,
    body_command,
    command_to_action,
    local_to_geodetic,
    px4_base_mode,
    px4_custom_mode,
    px4_mode_name,
    px4_mode_numbers,
    vehicle_endpoint,
)
from ldvrl_runtime.actions import Action, ActionSpeeds, VelocityCommand
from ldvrl_runtime.io import mavlink_wire as wire

MASK = 0x05C7  # the sink's contract: use vx, vy, vz, yaw_rate
FRAME_BODY_NED, FRAME_LOCAL_NED = 8, 1


# -- pure conventions ---------------------------------------------------------------------------------------
def test_px4_custom_mode_packs_main_mode_in_bits_16_23_and_sub_mode_in_24_31():
    assert px4_custom_mode("OFFBOARD") == 393216  # 6 * 2**16
    assert px4_custom_mode("POSCTL") == 196608  # 3 * 2**16
    assert px4_custom_mode("AUTO.LOITER") == 50593792  # 4 * 2**16 + 3 * 2**24 = 262144 + 50331648
    assert px4_custom_mode("AUTO.LAND") == 100925440  # 4 * 2**16 + 6 * 2**24 = 262144 + 100663296
    # the sink's decoder (written separately) names what the vehicle sends
    for mode in ("OFFBOARD", "POSCTL", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND"):
        assert wire.vehicle_mode(12, 2, px4_custom_mode(mode)) == mode


def test_px4_mode_names_and_numbers():
    assert px4_mode_numbers("OFFBOARD") == (6, 0) and px4_mode_numbers("AUTO.RTL") == (4, 5)
    assert px4_mode_name(6, 0) == "OFFBOARD" and px4_mode_name(4, 3) == "AUTO.LOITER"
    assert px4_mode_name(3, 0) == "POSCTL"
    assert px4_mode_name(4, 0) is None  # AUTO needs a sub mode
    assert px4_mode_name(99, 0) is None
    for bad in ("AUTO", "OFFBOARD.LOITER", "LOITER", "AUTO.NOWHERE"):
        with pytest.raises(ValueError, match="is not a PX4 mode"):
            px4_mode_numbers(bad)


def test_px4_base_mode_is_armed_with_the_custom_mode_flag():
    assert px4_base_mode("OFFBOARD") == 157  # 1 custom | 4 auto | 8 guided | 16 stabilize | 128 armed
    assert px4_base_mode("AUTO.LOITER") == 157
    assert px4_base_mode("POSCTL") == 209  # 1 custom | 16 stabilize | 64 manual input | 128 armed


def test_command_to_action_matches_the_table_within_1e_6():
    speeds = ActionSpeeds()  # 2 m/s, 1 m/s, 45 deg/s
    assert command_to_action(VelocityCommand(2.0, 0.0, 0.0, 0.0), speeds) == Action.MOVE_FORWARD
    assert command_to_action(VelocityCommand(0.0, 0.0, -1.0, 0.0), speeds) == Action.MOVE_DOWN
    # float32 of pi/4 is 0.78539819, 2.4e-8 from 0.785398163: the same action
    assert command_to_action(VelocityCommand(0.0, 0.0, 0.0, 0.78539819), speeds) == Action.TURN_RIGHT
    assert command_to_action(VelocityCommand(0.0, 2.0000009, 0.0, 0.0), speeds) == Action.MOVE_RIGHT  # 9e-7 off
    assert command_to_action(VelocityCommand(0.0, 2.0000011, 0.0, 0.0), speeds) is None  # 1.1e-6 off
    assert command_to_action(VelocityCommand(1.0, 1.0, 0.0, 0.0), speeds) is None  # a diagonal: no action
    assert command_to_action(VelocityCommand(0.0, 0.0, 0.0, 0.0), speeds) == Action.HOVER
    assert command_to_action(VelocityCommand(3.0, 0.0, 0.0, 0.0), ActionSpeeds(horizontal_mps=3.0)) == 6


def test_vehicle_endpoint_is_the_other_end_of_the_sinks_link():
    assert vehicle_endpoint("udpout:127.0.0.1:14540") == "udpin:127.0.0.1:14540"
    assert vehicle_endpoint("udpin:0.0.0.0:14540") == "udpout:127.0.0.1:14540"
    assert vehicle_endpoint("udp:0.0.0.0:14550") == "udpout:127.0.0.1:14550"
    assert vehicle_endpoint("tcp:10.0.0.2:5760") == "tcpin:10.0.0.2:5760"
    assert vehicle_endpoint("tcpin:0.0.0.0:5760") == "tcp:127.0.0.1:5760"
    for bad in ("/dev/ttyACM0", "127.0.0.1:14540", "udpout:127.0.0.1:port"):
        with pytest.raises(ValueError, match="answers a UDP or TCP link") as e:
            vehicle_endpoint(bad)
        assert repr(bad) in str(e.value)


# -- the mode rules, on an explicit clock --------------------------------------------------------------------
ACCEPTED, TEMPORARILY_REJECTED, DENIED = 0, 1, 2


def test_offboard_needs_one_set_point_less_than_com_of_loss_t_old_as_px4s_offboard_check():
    r = ModeRules(loss_s=1.0)
    assert r.mode == "AUTO.LOITER"
    assert r.request("OFFBOARD", 0.0) == TEMPORARILY_REJECTED  # no set-point at all
    r.setpoint(10.0)  # MAVSDK's example: one set-point, then start()
    assert r.signal_recent(10.0) and r.request("OFFBOARD", 10.0) == ACCEPTED
    assert r.mode == "OFFBOARD"
    assert r.counts == {"offboard_entered": 1, "offboard_rejected": 1, "offboard_lost": 0, "mode_denied": 0}


def test_a_set_point_is_recent_while_now_is_before_last_plus_com_of_loss_t():
    r = ModeRules(loss_s=1.0)
    r.setpoint(5.0)
    assert r.signal_recent(5.999)
    assert not r.signal_recent(6.0)  # PX4: now < last + COM_OF_LOSS_T, strictly
    assert r.request("OFFBOARD", 6.0) == TEMPORARILY_REJECTED and r.mode == "AUTO.LOITER"
    r2 = ModeRules(loss_s=0.3)
    r2.setpoint(5.0)
    assert r2.request("OFFBOARD", 5.31) == TEMPORARILY_REJECTED  # the parameter, not a constant


def test_offboard_is_left_for_the_hold_mode_after_com_of_loss_t_without_a_set_point():
    r = ModeRules(start_in_offboard=True, loss_s=1.0)
    r.setpoint(2.0)
    assert not r.update(2.999) and r.mode == "OFFBOARD"  # PX4: recent while now < last + COM_OF_LOSS_T
    assert r.update(3.0) and r.mode == "AUTO.LOITER"
    assert r.counts["offboard_lost"] == 1
    assert not r.update(9.0) and r.counts["offboard_lost"] == 1  # counted once


def test_start_in_offboard_keeps_it_until_a_stream_it_had_is_lost():
    r = ModeRules(start_in_offboard=True, hold_mode="POSCTL")
    assert not r.update(100.0) and r.mode == "OFFBOARD"  # no stream yet: nothing to lose
    r.setpoint(100.0)
    assert r.update(101.0) and r.mode == "POSCTL"


def test_hold_and_ending_modes_are_accepted_and_the_others_denied():
    r = ModeRules()
    assert r.request("POSCTL", 0.0) == ACCEPTED and r.mode == "POSCTL"
    assert r.request("AUTO.LAND", 0.0) == ACCEPTED and r.mode == "AUTO.LAND"
    r.back_to_hold()
    assert r.mode == "AUTO.LOITER"
    assert r.request("MANUAL", 0.0) == DENIED and r.request("AUTO.MISSION", 0.0) == DENIED
    assert r.request(None, 0.0) == DENIED
    assert r.counts["mode_denied"] == 3 and r.mode == "AUTO.LOITER"


def test_bad_mode_rule_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="hold_mode must be one of .* got 'MANUAL'"):
        ModeRules(hold_mode="MANUAL")
    with pytest.raises(ValueError, match="ModeRules.loss_s must be a positive number, got 0"):
        ModeRules(loss_s=0)
    with pytest.raises(ValueError, match=r"telemetry_hz must be in \[10, 50\], got 60"):
        VehicleConfig(telemetry_hz=60)
    with pytest.raises(ValueError, match=r"system_id must be an integer in \[1, 255\], got 0"):
        VehicleConfig(system_id=0)


# -- over the wire -------------------------------------------------------------------------------------------
class Companion:
    """A test sender: the companion computer's end (udpout to the vehicle), with a 20 Hz stream on demand."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=191)
        self._lock = threading.Lock()
        self._streaming = threading.Event()
        self._stop = threading.Event()
        self.stream_value = (0, 0.0, 0.0, 0.0, 0.0)  # time_boot_ms, vx, vy, vz, yaw_rate
        self.messages: list = []
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        self.heartbeat()

    def heartbeat(self) -> None:
        with self._lock:
            self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)

    def setpoint(self, ms: int, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0, *, frame=FRAME_BODY_NED, mask=MASK,
                 target=(1, 1)) -> None:
        with self._lock:
            self.conn.mav.set_position_target_local_ned_send(ms, target[0], target[1], frame, mask, 0, 0, 0,
                                                             vx, vy, vz, 0, 0, 0, 0, yaw_rate)

    def command(self, command: int, *params: float, target=(1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        with self._lock:
            self.conn.mav.command_long_send(target[0], target[1], command, 0, *p)

    def stream(self, on: bool) -> None:
        (self._streaming.set if on else self._streaming.clear)()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._streaming.is_set():
                ms, vx, vy, vz, w = self.stream_value
                self.setpoint(ms, vx, vy, vz, w)
            with self._lock:
                msg = self.conn.recv_match(blocking=False)
                while msg is not None:
                    self.messages.append((time.monotonic(), msg))
                    msg = self.conn.recv_match(blocking=False)
            time.sleep(0.05)

    def wait(self, predicate, timeout: float = 3.0, since: float = float("-inf")):
        """The first message received after ``since`` that satisfies ``predicate`` (None after ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for t, m in list(self.messages):
                if t >= since and predicate(m):
                    return m
            time.sleep(0.01)
        return None

    def ack(self, command: int, since: float):
        return self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, since=since)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.conn.close()


@pytest.fixture
def link():
    vehicle = SimVehicle("udpin:127.0.0.1:0", ActionSpeeds(), VehicleConfig(telemetry_hz=20.0))
    companion = Companion(vehicle.port)
    try:
        yield vehicle, companion
    finally:
        companion.close()
        vehicle.close()


def until(predicate, timeout: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_heartbeat_says_px4_quadrotor_armed_in_auto_loiter(link):
    vehicle, companion = link
    hb = companion.wait(lambda m: m.get_type() == "HEARTBEAT")
    assert hb is not None, "no heartbeat from the vehicle"
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.system_status) == (2, 12, 50593792, 4)
    assert hb.base_mode & 128 and hb.base_mode & 1
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)


def test_offboard_needs_the_stream_first_and_is_lost_when_it_stops(link):
    vehicle, companion = link
    t = time.monotonic()
    companion.command(176, 1, 6, 0)  # DO_SET_MODE, custom, OFFBOARD
    assert companion.ack(176, t).result == 1  # TEMPORARILY_REJECTED: no stream yet
    companion.stream(True)  # 20 Hz
    assert until(lambda: vehicle.counts["setpoints"] >= 1)
    t = time.monotonic()
    companion.command(176, 1, 6, 0)
    assert companion.ack(176, t).result == 0
    hb = companion.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 393216, since=t)
    assert hb is not None and vehicle.mode == "OFFBOARD"  # said at once in a heartbeat
    companion.stream(False)
    assert until(lambda: vehicle.mode == "AUTO.LOITER", timeout=4.0)  # COM_OF_LOSS_T (1 s) after the last one
    counts = vehicle.describe()["counts"]
    assert (counts["offboard_entered"], counts["offboard_rejected"], counts["offboard_lost"]) == (1, 1, 1)
    assert [m for _, m in vehicle.mode_log] == ["AUTO.LOITER", "OFFBOARD", "AUTO.LOITER"]


def test_set_points_in_other_frames_masks_or_for_others_are_ignored_and_counted(link):
    vehicle, companion = link
    companion.setpoint(100, 2.0, frame=0)  # MAV_FRAME_GLOBAL: not a local frame
    companion.setpoint(200, 2.0, mask=0x0DF8)  # a position set-point's mask
    companion.setpoint(300, 2.0, target=(2, 1))  # another vehicle
    companion.setpoint(400, 2.0, target=(1, 2))  # another component
    assert until(lambda: vehicle.counts["ignored_target"] == 2)
    assert vehicle.counts["ignored_frame"] == 1 and vehicle.counts["ignored_mask"] == 1
    assert vehicle.counts["setpoints"] == 0 and vehicle.latest() is None
    assert vehicle.wait_answer(0, 0, 0.0) is None  # none of them answers anything
    assert not vehicle.rules.signal_recent(time.monotonic())  # nor proves the companion alive


def test_command_acks(link):
    vehicle, companion = link
    cases = [((179,), 3),  # MAV_CMD_DO_SET_HOME: UNSUPPORTED
             ((176, 1, 1, 0), 2),  # DO_SET_MODE MANUAL: DENIED (the sim flies hold modes and OFFBOARD)
             ((176, 0, 6, 0), 2),  # no custom-mode flag in param1: DENIED
             ((176, 1, 3, 0), 0),  # POSCTL: ACCEPTED
             ((400, 1), 0),  # arm: it is armed
             ((400, 0), 2)]  # disarm in flight: DENIED
    for args, result in cases:
        t = time.monotonic()
        companion.command(*args)
        ack = companion.ack(args[0], t)
        assert ack is not None and ack.result == result, (args, ack)
    assert vehicle.mode == "POSCTL"
    c = vehicle.describe()["counts"]
    assert (c["unsupported_commands"], c["mode_denied"], c["commands"]) == (1, 2, 6)
    t = time.monotonic()
    companion.command(176, 1, 3, 0, target=(3, 1))  # for another system: not taken, not answered
    assert companion.wait(lambda m: m.get_type() == "COMMAND_ACK", timeout=0.3, since=t) is None
    assert vehicle.counts["commands"] == 6


def test_land_and_return_are_accepted_and_end_the_episode_once(link):
    vehicle, companion = link
    for command, mode, outcome in ((21, "AUTO.LAND", "landed"), (20, "AUTO.RTL", "returned")):
        t = time.monotonic()
        companion.command(command)
        assert companion.ack(command, t).result == 0
        assert vehicle.mode == mode
        assert vehicle.take_end_request() == outcome
        assert vehicle.take_end_request() is None
        assert vehicle.mode == "AUTO.LOITER"  # the next flight starts in hold again
    assert (vehicle.counts["land"], vehicle.counts["return"]) == (1, 1)


def test_telemetry_is_the_sim_state_in_ned(link):
    vehicle, companion = link
    # sim frame: x north, y west, z up; yaw counter-clockwise. Facing +y (yaw pi/2) is facing west: NED -pi/2.
    vehicle.publish_state(1.5, (1.0, 2.0, 3.0), math.pi / 2, (0.5, 1.0, -0.2), 0.1)
    t = time.monotonic()
    pos = companion.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == 1500, since=t)
    att = companion.wait(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms == 1500, since=t)
    assert pos is not None and att is not None
    assert (pos.x, pos.y, pos.z) == pytest.approx((1.0, -2.0, -3.0))
    assert (pos.vx, pos.vy, pos.vz) == pytest.approx((0.5, -1.0, 0.2))
    assert (att.roll, att.pitch, att.yaw, att.yawspeed) == pytest.approx((0.0, 0.0, -math.pi / 2, -0.1))


def test_the_answer_is_the_first_new_set_point_after_the_mark_with_the_decision_time(link):
    vehicle, companion = link
    companion.setpoint(600, 0.0)  # a failsafe Hover stamped ahead of the frames, streaming before the mark
    assert until(lambda: vehicle.counts["setpoints"] == 1)
    mark = vehicle.mark()
    assert mark == 1
    companion.setpoint(600, 0.0)  # its repeat after the mark: the same set-point, no answer
    companion.setpoint(400, 2.0)  # the previous decision: too old
    assert vehicle.wait_answer(500, mark, 0.3) is None
    companion.setpoint(500, 0.0, 0.0, 0.0, math.radians(45))  # the decision for the frames at 0.5 s
    companion.setpoint(500, 0.0, 0.0, 0.0, math.radians(45))  # repeated
    companion.setpoint(700, 0.0, 2.0)  # a later one: the first answer stays the answer
    assert until(lambda: vehicle.counts["setpoints"] == 6)
    answer = vehicle.wait_answer(500, mark, 1.0)
    assert answer is not None and (answer.time_boot_ms, answer.serial) == (500, 3)
    assert answer.command == pytest.approx(VelocityCommand(0.0, 0.0, 0.0, math.radians(45)))
    assert vehicle.counts["decisions"] == 4  # 600, 400, 500, 700: repeats are not new set-points
    assert vehicle.latest().time_boot_ms == 700


def test_the_vehicle_flies_a_set_point_only_in_offboard_and_only_from_the_table(link):
    vehicle, _ = link
    sp_forward = Setpoint(1, 0, VelocityCommand(2.0, 0.0, 0.0, 0.0), 0.0)
    assert vehicle.action_for(sp_forward) == (int(Action.HOVER), "hold_mode")
    vehicle.rules.mode = "OFFBOARD"
    vehicle.rules.setpoint(time.monotonic() + 60)  # keep the loss rule away for this check
    assert vehicle.action_for(sp_forward) == (int(Action.MOVE_FORWARD), "offboard")
    diagonal = Setpoint(2, 0, VelocityCommand(1.0, 1.0, 0.0, 0.0), 0.0)
    assert vehicle.action_for(diagonal) == (int(Action.HOVER), "off_table")
    assert vehicle.action_for(None) == (int(Action.HOVER), "no_setpoint")
    assert (vehicle.counts["hold_steps"], vehicle.counts["offboard_steps"], vehicle.counts["off_table"]) == (1, 1, 1)


def test_a_link_the_vehicle_cannot_open_is_one_error_naming_it():
    with pytest.raises(ValueError, match=r"'udpin:256\.1\.1\.1:14540': '256\.1\.1\.1' is not an IPv4 address"):
        SimVehicle("udpin:256.1.1.1:14540", ActionSpeeds())
    with pytest.raises(ValueError, match=r"cannot open 'udpin:192\.0\.2\.1:14540'"):  # TEST-NET-1: not here
        SimVehicle("udpin:192.0.2.1:14540", ActionSpeeds())


# -- free flight (sim serve): any velocity, body or local NED -------------------------------------------------
def test_body_command_rotates_a_local_ned_velocity_into_the_body_frame():
    north = Setpoint(1, 0, VelocityCommand(0.0, 0.0, 0.0, 0.0), 0.0, velocity_ned=(1.0, 0.0, -0.5))
    # heading north: north is forward; heading east (NED yaw +pi/2): north is to the left
    assert body_command(north, 0.0) == VelocityCommand(1.0, 0.0, 0.5, 0.0)
    f, r, u, w = body_command(north, math.pi / 2)
    assert (f, r, u, w) == (pytest.approx(0.0, abs=1e-12), pytest.approx(-1.0), 0.5, 0.0)
    # an absolute yaw: a rate of YAW_GAIN * error, capped at MPC_YAWRAUTO_MAX (45 deg/s)
    turn = Setpoint(2, 0, VelocityCommand(0.0, 0.0, 0.0, 0.0), 0.0, velocity_ned=(0.0, 0.0, 0.0), yaw_ned=0.5)
    assert body_command(turn, 0.2).yaw_right == pytest.approx(0.3)
    assert body_command(turn, -1.0).yaw_right == pytest.approx(math.radians(45))
    # limits: 12 m/s horizontal, 1.5 m/s down, 3 m/s up
    fast = Setpoint(3, 0, VelocityCommand(30.0, 40.0, -9.0, 0.0), 0.0)
    assert body_command(fast, 0.0) == VelocityCommand(pytest.approx(7.2), pytest.approx(9.6), -1.5, 0.0)


def test_command_for_snaps_a_table_velocity_and_flies_any_other_as_given(link):
    vehicle, _ = link
    near_turn = Setpoint(1, 0, VelocityCommand(0.0, 0.0, 0.0, 0.78539819), 0.0)  # pi/4 in float32
    assert vehicle.command_for(near_turn) == (VelocityCommand(0.0, 0.0, 0.0, 0.0), "hold_mode")
    vehicle.rules.mode = "OFFBOARD"
    vehicle.rules.setpoint(time.monotonic() + 60)
    assert vehicle.command_for(near_turn) == (ActionSpeeds().command(int(Action.TURN_RIGHT)), "offboard")
    slow = Setpoint(2, 0, VelocityCommand(0.7, -0.2, 0.1, 0.0), 0.0)
    assert vehicle.command_for(slow) == (VelocityCommand(0.7, -0.2, 0.1, 0.0), "offboard")
    assert vehicle.command_for(None)[1] == "no_setpoint"


def test_local_ned_velocity_set_points_with_yaw_or_yaw_rate_are_taken(link):
    vehicle, companion = link
    companion.setpoint(10, 1.0, 0.5, -0.2, 0.3, frame=FRAME_LOCAL_NED)  # velocity + yaw rate
    assert until(lambda: vehicle.counts["setpoints"] == 1)
    sp = vehicle.latest()
    assert sp.velocity_ned == (1.0, 0.5, pytest.approx(-0.2)) and sp.yaw_ned is None
    assert sp.command.yaw_right == pytest.approx(0.3)
    with companion._lock:  # MAVSDK's set_velocity_ned: velocity + absolute yaw (mask 2503)
        companion.conn.mav.set_position_target_local_ned_send(20, 1, 1, FRAME_LOCAL_NED, 2503, 0, 0, 0,
                                                              0.0, 2.0, 0.0, 0, 0, 0, 1.25, 0)
    assert until(lambda: vehicle.counts["setpoints"] == 2)
    assert vehicle.latest().velocity_ned == (0.0, 2.0, 0.0) and vehicle.latest().yaw_ned == 1.25
    assert vehicle.counts["setpoints_local_ned"] == 2 and vehicle.counts["ignored_mask"] == 0


def test_local_to_geodetic_is_the_documented_origin_plus_metres():
    assert local_to_geodetic(0.0, 0.0, 0.0) == GEODETIC_ORIGIN
    lat, lon, alt = local_to_geodetic(111.32, 0.0, -10.0)  # ~0.001 deg of latitude, 10 m up
    assert lat == pytest.approx(GEODETIC_ORIGIN[0] + 0.001, abs=1e-6) and lon == GEODETIC_ORIGIN[1]
    assert alt == GEODETIC_ORIGIN[2] + 10.0
    _, lon2, _ = local_to_geodetic(0.0, 100.0, 0.0)
    assert lon2 > GEODETIC_ORIGIN[1]  # east is +longitude


def test_what_clients_ask_at_connection_is_answered(link):
    vehicle, companion = link
    # AUTOPILOT_VERSION (148), HOME_POSITION (242), SYS_STATUS (1), EXTENDED_SYS_STATE (245), GLOBAL_POSITION_INT
    for msg_id, kind in ((148, "AUTOPILOT_VERSION"), (242, "HOME_POSITION"), (245, "EXTENDED_SYS_STATE")):
        t = time.monotonic()
        companion.command(512, msg_id)  # MAV_CMD_REQUEST_MESSAGE
        assert companion.ack(512, t).result == 0
        assert companion.wait(lambda m, k=kind: m.get_type() == k, since=t) is not None, kind
    t = time.monotonic()
    companion.command(512, 999)  # a message it does not have
    assert companion.ack(512, t).result == 2  # DENIED
    home = companion.wait(lambda m: m.get_type() == "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (473977420, 85455940, 488000)
    ver = companion.wait(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    assert ver.capabilities == 8 | 16 | 128
    vehicle.publish_state(1.0, (10.0, -20.0, 5.0), 0.0, (0.0, 0.0, 0.0), 0.0)  # sim x, y, z up
    gp = companion.wait(lambda m: m.get_type() == "GLOBAL_POSITION_INT" and m.time_boot_ms == 1000)
    lat, lon, alt = local_to_geodetic(10.0, 20.0, -5.0)  # NED: north 10, east 20, down -5
    assert (gp.lat, gp.lon, gp.alt, gp.relative_alt) == (round(lat * 1e7), round(lon * 1e7), 493000, 5000)
    st = companion.wait(lambda m: m.get_type() == "SYS_STATUS")
    assert st.battery_remaining == -1 and st.onboard_control_sensors_health == 1 | 2 | 4 | 8 | 32
    t = time.monotonic()
    companion.command(511, 33, 1e6)  # SET_MESSAGE_INTERVAL GLOBAL_POSITION_INT 1 Hz
    assert companion.ack(511, t).result == 0
    t = time.monotonic()
    companion.command(511, 24, 1e6)  # GPS_RAW_INT: not streamed
    assert companion.ack(511, t).result == 2
    assert vehicle.describe()["unsupported_command_ids"] == []


def test_parameters_are_listed_read_and_only_com_of_loss_t_is_set(link):
    vehicle, companion = link
    t = time.monotonic()
    with companion._lock:
        companion.conn.mav.param_request_list_send(1, 1)
    assert until(lambda: len([m for tm, m in companion.messages if tm >= t and m.get_type() == "PARAM_VALUE"]) >= 9)
    values = {m.param_id: m for tm, m in companion.messages if tm >= t and m.get_type() == "PARAM_VALUE"}
    assert set(values) == {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MAV_SYS_ID", "MAV_TYPE", "MPC_XY_VEL_MAX",
                           "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MC_YAWRATE_MAX", "MPC_YAWRAUTO_MAX"}
    assert values["COM_OF_LOSS_T"].param_value == 1.0 and values["COM_OF_LOSS_T"].param_type == 9
    # int32 bytewise in the float field, as PX4 (COM_OBL_RC_ACT 5 = Hold mode)
    import struct
    raw = values["COM_OBL_RC_ACT"]
    assert raw.param_type == 6 and struct.unpack("<i", struct.pack("<f", raw.param_value))[0] == 5
    t = time.monotonic()
    with companion._lock:
        companion.conn.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 0.4, 9)
        companion.conn.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 99.0, 9)
    echo = companion.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "MPC_XY_VEL_MAX", since=t)
    assert echo.param_value == 12.0  # read-only: the value it applies
    assert vehicle.rules.loss_s == pytest.approx(0.4) and vehicle.counts["params_set"] == 1
