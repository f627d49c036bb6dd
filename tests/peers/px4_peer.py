#!/usr/bin/env python3
"""A PX4-like vehicle on MAVLink 2 (pymavlink), the far end of mavlink-bridge in tests.

It listens on UDP (udpin), replies to whoever last sent to it, and acts as a PX4
autopilot (system 1, component 1):

- HEARTBEAT at 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4) with the base and PX4
  custom mode it is in; ATTITUDE_QUATERNION, ATTITUDE and LOCAL_POSITION_NED at 50 Hz
  with fixed values (below); a TIMESYNC request at 1 Hz;
- acknowledges COMMAND_LONG (MAV_RESULT_ACCEPTED) and follows DO_SET_MODE and
  COMPONENT_ARM_DISARM in the mode it reports;
- with --foreign, also sends, as another system (and as another component of its
  own system), heartbeats claiming to be armed in OFFBOARD and a bogus position:
  a bridge must ignore them.

It records every message from the bridge with its arrival time (s since the peer
started) and writes a JSON report at the end, after --duration or on SIGTERM (with
--progress, also the counts of
each message type to REPORT.progress every 0.5 s).
Prints "ready" once listening.

Two opt-in flags make it stricter and make it move; without them it is exactly the
vehicle above. All times below are s since the peer started, like those of "received".

--px4-rules: PX4's offboard and arming rules (PX4 user guide, "Offboard Mode").
  - DO_SET_MODE to OFFBOARD (main mode 6) is accepted only if a setpoint stream
    (SET_ATTITUDE_TARGET or SET_POSITION_TARGET_LOCAL_NED, any target) has lasted more
    than 1 s with no gap over 0.5 s, up to the command (PX4: "more than 2 Hz" for "at
    least a second"); else COMMAND_ACK MAV_RESULT_TEMPORARILY_REJECTED, mode unchanged.
    Other modes are accepted as they come.
  - Arming only on COMPONENT_ARM_DISARM param1 = 1: the base mode of DO_SET_MODE is
    ignored. Any other param1 disarms, which is MAV_RESULT_DENIED while armed and not
    landed (landed: height < 0.1 m and speed < 0.3 m/s). There is no forced disarm
    (param2 = 21196 is not honoured).
  - Offboard loss: in OFFBOARD (armed or not) with no setpoint for longer than
    --of-loss-t s (COM_OF_LOSS_T), it switches itself to AUTO.LAND (main 4, sub 6).
    In AUTO.LAND, armed and landed, it disarms itself.
  - HEARTBEAT system_status is MAV_STATE_ACTIVE when armed, MAV_STATE_STANDBY otherwise.
  Without --dynamics "landed" is judged on the fixed state (3 m up, moving): disarming
  while armed is always denied and AUTO.LAND never reaches the ground.
  Report keys: "offboard_refused_at" (list of refused DO_SET_MODE), "disarm_denied_at"
  (list), and, null until it happens, the first time of each: "offboard_at" (OFFBOARD
  entered on command), "armed_at" / "disarmed_at" (arming / disarming on command),
  "failsafe_at" (switch to AUTO.LAND on offboard loss), "auto_disarm_at".

--dynamics: instead of the fixed state, a point mass with an attitude, stepped at a
  fixed 250 Hz as real time passes. It starts landed, level, nose north, at rest at
  --start X,Y (world ENU, m). State and messages are NED/FRD as PX4's: position and
  velocity NED, attitude q NED->FRD (w, x, y, z; rotates FRD vectors into NED), body
  rates FRD.
  State messages go out at 200 Hz (50 Hz without --dynamics).
  - Armed and in OFFBOARD, the latest SET_ATTITUDE_TARGET acts until the next one:
    body_roll/pitch/yaw_rate (FRD, rad/s) are followed exactly (q' = 1/2 q (x) (0, w)),
    thrust (clamped to 0..1) accelerates it by thrust * g / --hover-thrust along body
    -z, plus gravity (g = 9.81 m/s^2); semi-implicit Euler. Its type_mask and q are not
    read; SET_POSITION_TARGET_LOCAL_NED counts for --px4-rules but does not fly it.
  - Otherwise (not armed, or any other mode, AUTO.LAND included): on the ground it
    stays where it is; in the air it levels (heading kept), stops horizontally and
    descends at 0.7 m/s.
  - Ground: height never goes below 0; on contact a downward velocity becomes 0 and,
    with thrust below hover, the horizontal velocity too, and it levels (heading kept,
    body rates 0).
  Report keys: "track": [[t, x, y, z, vx, vy, vz, armed (0/1), custom_mode], ...] every
  0.1 s of simulated time from t = 0 (ENU, m and m/s, rounded to 0.1 mm), and "final":
  {"position_enu": [x, y, z], "velocity_enu": [vx, vy, vz], "armed": bool,
  "custom_mode": int}.

Stopping the heartbeat (--stop-heartbeat-after) stands for a lost link: from then on
commands and setpoints are recorded but not acted on (so --px4-rules fails safe).
"""

import argparse
import signal
import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

# What the vehicle reports (NED/FRD): level, nose east (yaw +90°), body rates
# (0.1, 0.2, 0.3) rad/s FRD, at (1, 2, -3) m moving at (0.5, -0.25, 0.1) m/s.
Q_NED_FRD = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
RATES_FRD = (0.1, 0.2, 0.3)
POSITION_NED = (1.0, 2.0, -3.0)
VELOCITY_NED = (0.5, -0.25, 0.1)

# PX4 custom modes: custom_mode = sub_mode << 24 | main_mode << 16.
PX4_MAIN_OFFBOARD = 6
PX4_MODE_AUTO_LAND = (6 << 24) | (4 << 16)  # main AUTO (4), sub mode LAND (6)

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
SETPOINTS = ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED")

# --px4-rules
STREAM_MIN_AGE = 1.0  # s: OFFBOARD needs a setpoint stream older than this ...
STREAM_MAX_GAP = 0.5  # s: ... with no gap longer than this (PX4: "more than 2 Hz")
LANDED_HEIGHT = 0.1  # m: landed below this height ...
LANDED_SPEED = 0.3  # m/s: ... and this speed (disarm allowed, AUTO.LAND disarms)

# --dynamics
G = 9.81  # m/s^2
SIM_DT = 1.0 / 250.0  # s, fixed step
TRACK_EVERY = 25  # steps: the report's track at 10 Hz
LAND_SPEED = 0.7  # m/s, descent when airborne without offboard control (MPC_LAND_SPEED)


def plain(v):
    """JSON has no NaN (ODOMETRY's unknown fields are NaN): null instead."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


def record(msg, t):
    d = {k: plain(v) for k, v in msg.to_dict().items()}
    d["t"] = t
    d["src_system"] = msg.get_srcSystem()
    d["src_component"] = msg.get_srcComponent()
    return d


def px4_main_mode(custom_mode):
    return (custom_mode >> 16) & 0xFF


def ned_enu(v):
    """NED <-> ENU (the same swap both ways): (x, y, z) -> (y, x, -z)."""
    return (v[1], v[0], -v[2])


# Quaternions (w, x, y, z), Hamilton convention as PX4's: the attitude q (NED->FRD)
# takes FRD coordinates to NED ones, v_ned = q (x) (0, v_frd) (x) q*.

def q_mul(a, b):
    """The Hamilton product a (x) b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def q_normalized(q):
    n = math.sqrt(sum(c * c for c in q))
    return tuple(c / n for c in q)


def q_rotate(q, v):
    """v (FRD) in NED for the attitude q."""
    w, x, y, z = q
    _, rx, ry, rz = q_mul(q_mul(q, (0.0, v[0], v[1], v[2])), (w, -x, -y, -z))
    return (rx, ry, rz)


def q_body_step(rates, dt):
    """exp(1/2 (0, w) dt): the body rotation in dt at constant body rates w (rad/s).

    q (x) q_body_step(w, dt) solves q' = 1/2 q (x) (0, w) exactly over the step.
    """
    wx, wy, wz = rates
    n = math.sqrt(wx * wx + wy * wy + wz * wz)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(n * dt / 2) / n
    return (math.cos(n * dt / 2), wx * s, wy * s, wz * s)


def q_euler(q):
    """Roll, pitch, yaw (rad; Tait-Bryan ZYX, as ATTITUDE reports them) of q."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def q_level(q):
    """q without its roll and pitch: level, same heading."""
    yaw = q_euler(q)[2]
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def norm(v):
    return math.sqrt(sum(c * c for c in v))


class Px4Rules:
    """PX4's offboard and arming rules (--px4-rules) and what they decided.

    Only the setpoint stream is kept here; the modes stay with the main loop.
    """

    def __init__(self, of_loss_t):
        self.of_loss_t = of_loss_t  # s, COM_OF_LOSS_T
        self.stream_start = None  # s, first setpoint of the current unbroken stream
        self.last_setpoint = None  # s, latest setpoint
        # The report's keys: lists of every refusal, else the first time (or None).
        self.events = {
            "offboard_refused_at": [],
            "disarm_denied_at": [],
            "offboard_at": None,
            "armed_at": None,
            "disarmed_at": None,
            "failsafe_at": None,
            "auto_disarm_at": None,
        }

    def setpoint(self, t):
        """A setpoint arrived at t: a gap longer than STREAM_MAX_GAP starts a new stream."""
        if self.last_setpoint is None or t - self.last_setpoint > STREAM_MAX_GAP:
            self.stream_start = t
        self.last_setpoint = t

    def offboard_ready(self, t):
        """Whether PX4 would switch to OFFBOARD at t: a stream older than 1 s, unbroken."""
        return (self.last_setpoint is not None
                and t - self.last_setpoint <= STREAM_MAX_GAP
                and t - self.stream_start > STREAM_MIN_AGE)

    def offboard_lost(self, t):
        """Whether the setpoints have stopped for longer than COM_OF_LOSS_T at t."""
        return self.last_setpoint is None or t - self.last_setpoint > self.of_loss_t

    def first(self, key, t):
        if self.events[key] is None:
            self.events[key] = t


class PointMass:
    """The vehicle of --dynamics: a point mass with an attitude (see the module doc).

    position and velocity NED (m, m/s), q NED->FRD, rates FRD (rad/s); stepped at
    SIM_DT, advance() catching up with real time.
    """

    def __init__(self, start_enu, hover_thrust):
        self.position = (start_enu[1], start_enu[0], 0.0)
        self.velocity = (0.0, 0.0, 0.0)
        self.q = (1.0, 0.0, 0.0, 0.0)  # level, nose north
        self.rates = (0.0, 0.0, 0.0)
        self.hover_thrust = hover_thrust
        # The latest SET_ATTITUDE_TARGET: body rates FRD, normalised thrust.
        self.setpoint_rates = (0.0, 0.0, 0.0)
        self.setpoint_thrust = 0.0
        self.steps = 0
        self.track = []

    @property
    def t(self):
        return self.steps * SIM_DT

    def set_attitude_target(self, msg):
        self.setpoint_rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        self.setpoint_thrust = min(max(msg.thrust, 0.0), 1.0)

    def landed(self):
        return -self.position[2] < LANDED_HEIGHT and norm(self.velocity) < LANDED_SPEED

    def advance(self, t, armed, custom_mode):
        """Steps up to t (s) in the given arming state and mode."""
        offboard = armed and px4_main_mode(custom_mode) == PX4_MAIN_OFFBOARD
        while self.t + SIM_DT <= t:
            if self.steps % TRACK_EVERY == 0:
                self.record(armed, custom_mode)
            self.step(offboard)
            self.steps += 1

    def step(self, offboard):
        dt = SIM_DT
        vn, ve, vd = self.velocity
        thrust = self.setpoint_thrust if offboard else 0.0
        if offboard:
            # Rates followed exactly (no rate loop); thrust along body -z, gravity down.
            self.rates = self.setpoint_rates
            self.q = q_normalized(q_mul(self.q, q_body_step(self.rates, dt)))
            an, ae, ad = q_rotate(self.q, (0.0, 0.0, -thrust * G / self.hover_thrust))
            vn, ve, vd = vn + an * dt, ve + ae * dt, vd + (ad + G) * dt
        elif self.position[2] < 0.0:
            # Airborne without offboard control: level, hold position, descend (as AUTO.LAND).
            self.rates = (0.0, 0.0, 0.0)
            self.q = q_level(self.q)
            vn, ve, vd = 0.0, 0.0, LAND_SPEED
        else:
            # On the ground without offboard control: stays where it is.
            vn, ve, vd = 0.0, 0.0, 0.0
        n, e, d = self.position
        n, e, d = n + vn * dt, e + ve * dt, d + vd * dt  # semi-implicit: new velocity
        if d >= 0.0:
            # Ground contact: no lower than the ground, no downward speed; below hover
            # thrust it also stops sliding and sits level.
            d, vd = 0.0, min(vd, 0.0)
            if thrust < self.hover_thrust:
                vn, ve = 0.0, 0.0
                self.q = q_level(self.q)
                self.rates = (0.0, 0.0, 0.0)
        self.position = (n, e, d)
        self.velocity = (vn, ve, vd)

    def record(self, armed, custom_mode):
        row = [self.t, *ned_enu(self.position), *ned_enu(self.velocity)]
        self.track.append([round(c, 4) + 0.0 for c in row] + [int(armed), custom_mode])

    def final(self, armed, custom_mode):
        # + 0.0: on the ground, -0.0 (the height of z_ned = 0) as 0.0.
        return {
            "position_enu": [c + 0.0 for c in ned_enu(self.position)],
            "velocity_enu": [c + 0.0 for c in ned_enu(self.velocity)],
            "armed": armed,
            "custom_mode": custom_mode,
        }


def start_xy(text):
    """--start X,Y (m)."""
    try:
        x, y = (float(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError("expected X,Y in metres, got %r" % text)
    return x, y


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", required=True, help="ADDR:PORT to listen on")
    p.add_argument("--report", required=True, help="JSON report file")
    p.add_argument("--duration", type=float, default=30.0, help="stop after this long, s")
    p.add_argument("--exit-after-land", type=float, default=-1.0,
                   help="stop this long after the first land command (negative: never)")
    p.add_argument("--stop-heartbeat-after", type=float, default=-1.0,
                   help="stop sending heartbeats (and everything else) after this long, s")
    p.add_argument("--foreign", action="store_true",
                   help="also send as other system/component ids")
    p.add_argument("--progress", action="store_true",
                   help="write message counts to REPORT.progress every 0.5 s")
    p.add_argument("--px4-rules", action="store_true",
                   help="enforce PX4's offboard, arming and offboard-loss rules")
    p.add_argument("--of-loss-t", type=float, default=1.0,
                   help="with --px4-rules: offboard loss timeout (COM_OF_LOSS_T), s")
    p.add_argument("--dynamics", action="store_true",
                   help="fly a point mass instead of reporting a fixed state")
    p.add_argument("--start", type=start_xy, default=(0.0, 0.0), metavar="X,Y",
                   help="with --dynamics: start position, world ENU, m "
                        "(write --start=-1,2 for a negative X)")
    p.add_argument("--hover-thrust", type=float, default=0.5,
                   help="with --dynamics: normalised thrust that holds the vehicle up")
    args = p.parse_args()
    if not 0.0 < args.hover_thrust <= 1.0:
        p.error("--hover-thrust must be in (0, 1]")
    if args.of_loss_t < 0.0:
        p.error("--of-loss-t must not be negative")

    conn = mavutil.mavlink_connection("udpin:" + args.listen, source_system=1, source_component=1)
    mav = conn.mav
    print("ready", flush=True)
    start = time.monotonic()
    now = lambda: time.monotonic() - start  # noqa: E731
    base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    custom_mode = 3 << 16  # POSCTL
    received = []
    timesync_requests = {}
    land_at = None
    next_hb = 0.0
    next_state = 0.0
    next_foreign = 0.0
    next_timesync = 0.5
    next_progress = 0.5
    rules = Px4Rules(args.of_loss_t) if args.px4_rules else None
    sim = PointMass(args.start, args.hover_thrust) if args.dynamics else None

    def landed():
        if sim is not None:
            return sim.landed()
        return -POSITION_NED[2] < LANDED_HEIGHT and norm(VELOCITY_NED) < LANDED_SPEED

    def write_report():
        report = {
            "received": received,
            "final_base_mode": base_mode,
            "final_custom_mode": custom_mode,
            "timesync_requests": list(timesync_requests.values()),
            "land_at": land_at,
            "ended_at": now(),
        }
        if rules is not None:
            report.update(rules.events)
        if sim is not None:
            report["track"] = sim.track
            report["final"] = sim.final(bool(base_mode & ARMED), custom_mode)
        tmp = args.report + ".tmp"
        with open(tmp, "w") as f:
            json.dump(report, f)
        os.replace(tmp, args.report)

    counts = {}

    def write_progress():
        # Counts (and, with --dynamics, the state now): cheap enough to rewrite
        # twice a second.
        progress = {"counts": counts, "t": now()}
        if sim is not None:
            progress["state"] = sim.final(bool(base_mode & ARMED), custom_mode)
        tmp = args.report + ".progress.tmp"
        with open(tmp, "w") as f:
            json.dump(progress, f)
        os.replace(tmp, args.report + ".progress")

    # SIGTERM ends the run as --duration does: the report is written.
    stopping = []
    signal.signal(signal.SIGTERM, lambda *_: stopping.append(True))

    while not stopping:
        t = now()
        if t >= args.duration:
            break
        if (land_at is not None and args.exit_after_land >= 0
                and t - land_at >= args.exit_after_land):
            break
        if sim is not None:
            sim.advance(t, bool(base_mode & ARMED), custom_mode)
        if rules is not None:
            # What PX4 does by itself: offboard-loss failsafe, disarm once landed.
            if px4_main_mode(custom_mode) == PX4_MAIN_OFFBOARD and rules.offboard_lost(t):
                custom_mode = PX4_MODE_AUTO_LAND
                rules.first("failsafe_at", t)
            if custom_mode == PX4_MODE_AUTO_LAND and base_mode & ARMED and landed():
                base_mode &= ~ARMED
                rules.first("auto_disarm_at", t)
        talking = args.stop_heartbeat_after < 0 or t < args.stop_heartbeat_after
        if talking and t >= next_hb:
            status = mavlink.MAV_STATE_STANDBY
            if rules is not None and base_mode & ARMED:
                status = mavlink.MAV_STATE_ACTIVE
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                               base_mode, custom_mode, status)
            next_hb += 1.0
        if talking and t >= next_state:
            ms = int(t * 1000)
            if sim is None:
                mav.attitude_quaternion_send(ms, *Q_NED_FRD, *RATES_FRD, [0.0, 0.0, 0.0, 0.0])
                mav.attitude_send(ms, 0.0, 0.0, math.pi / 2, *RATES_FRD)
                mav.local_position_ned_send(ms, *POSITION_NED, *VELOCITY_NED)
            else:
                mav.attitude_quaternion_send(ms, *sim.q, *sim.rates, [0.0, 0.0, 0.0, 0.0])
                mav.attitude_send(ms, *q_euler(sim.q), *sim.rates)
                mav.local_position_ned_send(ms, *sim.position, *sim.velocity)
            # With --dynamics the state stands in for the motion capture too (the
            # pipeline's simulated mocap samples vehicle/state): 200 Hz, as the
            # control loop; the fixed state goes out at 50 Hz.
            next_state += 0.02 if sim is None else 0.005
        if talking and t >= next_timesync:
            ts1 = int(time.monotonic_ns())
            timesync_requests[ts1] = {"ts1": ts1, "answered": False}
            mav.timesync_send(0, ts1)
            next_timesync += 1.0
        if talking and args.foreign and t >= next_foreign:
            armed_offboard = ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            for sysid, compid in ((2, 1), (1, 99)):
                mav.srcSystem, mav.srcComponent = sysid, compid
                mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                   armed_offboard, 6 << 16, mavlink.MAV_STATE_ACTIVE)
                mav.local_position_ned_send(int(t * 1000), 99.0, 99.0, 99.0, 0.0, 0.0, 0.0)
            mav.srcSystem, mav.srcComponent = 1, 1
            next_foreign += 0.2
        if args.progress and t >= next_progress:
            write_progress()
            next_progress += 0.5

        msg = conn.recv_match(blocking=True, timeout=0.002)
        while msg is not None:
            kind = msg.get_type()
            if kind != "BAD_DATA":
                arrival = now()
                received.append(record(msg, arrival))
                counts[kind] = counts.get(kind, 0) + 1
                if kind == "COMMAND_LONG" and talking:
                    cmd = msg.command
                    result = mavlink.MAV_RESULT_ACCEPTED
                    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
                        mode = (int(msg.param3) << 24) | (int(msg.param2) << 16)
                        offboard = px4_main_mode(mode) == PX4_MAIN_OFFBOARD
                        if rules is None:
                            base_mode |= int(msg.param1)
                            custom_mode = mode
                        elif offboard and not rules.offboard_ready(arrival):
                            result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                            rules.events["offboard_refused_at"].append(arrival)
                        else:
                            # PX4 takes the custom mode only: the base mode never arms.
                            if offboard:
                                rules.first("offboard_at", arrival)
                            custom_mode = mode
                        if (result == mavlink.MAV_RESULT_ACCEPTED and int(msg.param2) == 4
                                and int(msg.param3) == 6 and land_at is None):
                            land_at = arrival
                    elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                        armed = bool(base_mode & ARMED)
                        if msg.param1 == 1.0:
                            if rules is not None and not armed:
                                rules.first("armed_at", arrival)
                            base_mode |= ARMED
                        elif rules is not None and armed and not landed():
                            result = mavlink.MAV_RESULT_DENIED
                            rules.events["disarm_denied_at"].append(arrival)
                        else:
                            if rules is not None and armed:
                                rules.first("disarmed_at", arrival)
                            base_mode &= ~ARMED
                    mav.command_ack_send(cmd, result, 0, 0,
                                         msg.get_srcSystem(), msg.get_srcComponent())
                elif kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in timesync_requests:
                    timesync_requests[msg.ts1]["answered"] = True
                elif kind in SETPOINTS and talking:
                    if rules is not None:
                        rules.setpoint(arrival)
                    if sim is not None and kind == "SET_ATTITUDE_TARGET":
                        sim.set_attitude_target(msg)
            msg = conn.recv_match(blocking=False)

    write_report()
    print("peer done: %d messages received" % len(received), flush=True)


if __name__ == "__main__":
    sys.exit(main())
