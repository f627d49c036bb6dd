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
started) and writes a JSON report at the end (with --progress, also the counts of
each message type to REPORT.progress every 0.5 s).
Prints "ready" once listening.
"""

import argparse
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


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--listen", required=True, help="ADDR:PORT to listen on")
    p.add_argument("--report", required=True, help="JSON report file")
    p.add_argument("--duration", type=float, default=30.0, help="stop after this long, s")
    p.add_argument("--exit-after-land", type=float, default=-1.0,
                   help="stop this long after the first land command (negative: never)")
    p.add_argument("--stop-heartbeat-after", type=float, default=-1.0,
                   help="stop sending heartbeats (and everything else) after this long, s")
    p.add_argument("--foreign", action="store_true", help="also send as other system/component ids")
    p.add_argument("--progress", action="store_true", help="write message counts to REPORT.progress every 0.5 s")
    args = p.parse_args()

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

    def write_report():
        tmp = args.report + ".tmp"
        with open(tmp, "w") as f:
            json.dump({
                "received": received,
                "final_base_mode": base_mode,
                "final_custom_mode": custom_mode,
                "timesync_requests": list(timesync_requests.values()),
                "land_at": land_at,
                "ended_at": now(),
            }, f)
        os.replace(tmp, args.report)

    counts = {}

    def write_progress():
        # Counts only: cheap enough to rewrite twice a second.
        tmp = args.report + ".progress.tmp"
        with open(tmp, "w") as f:
            json.dump({"counts": counts, "t": now()}, f)
        os.replace(tmp, args.report + ".progress")

    while True:
        t = now()
        if t >= args.duration:
            break
        if land_at is not None and args.exit_after_land >= 0 and t - land_at >= args.exit_after_land:
            break
        talking = args.stop_heartbeat_after < 0 or t < args.stop_heartbeat_after
        if talking and t >= next_hb:
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                               base_mode, custom_mode, mavlink.MAV_STATE_STANDBY)
            next_hb += 1.0
        if talking and t >= next_state:
            ms = int(t * 1000)
            mav.attitude_quaternion_send(ms, *Q_NED_FRD, *RATES_FRD, [0.0, 0.0, 0.0, 0.0])
            mav.attitude_send(ms, 0.0, 0.0, math.pi / 2, *RATES_FRD)
            mav.local_position_ned_send(ms, *POSITION_NED, *VELOCITY_NED)
            next_state += 0.02
        if talking and t >= next_timesync:
            ts1 = int(time.monotonic_ns())
            timesync_requests[ts1] = {"ts1": ts1, "answered": False}
            mav.timesync_send(0, ts1)
            next_timesync += 1.0
        if talking and args.foreign and t >= next_foreign:
            armed_offboard = mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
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
                    if cmd == mavlink.MAV_CMD_DO_SET_MODE:
                        base_mode |= int(msg.param1)
                        custom_mode = (int(msg.param3) << 24) | (int(msg.param2) << 16)
                        if int(msg.param2) == 4 and int(msg.param3) == 6 and land_at is None:
                            land_at = arrival
                    elif cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                        if msg.param1 == 1.0:
                            base_mode |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                        else:
                            base_mode &= ~mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                    mav.command_ack_send(cmd, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                         msg.get_srcSystem(), msg.get_srcComponent())
                elif kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 in timesync_requests:
                    timesync_requests[msg.ts1]["answered"] = True
            msg = conn.recv_match(blocking=False)

    write_report()
    print("peer done: %d messages received" % len(received), flush=True)


if __name__ == "__main__":
    sys.exit(main())
