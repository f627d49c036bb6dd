#!/usr/bin/env python3
"""An independent NatNet encoder: frames of mocap data (NAT_FRAMEOFDATA, message 7)
built with `struct` from the published NatNet 3.x/4.x packet layout, for testing
quad-ilc's decoder (services/mocap-feed/src/natnet.rs) without Motive.

Layout (all little-endian; "[size]" is an int32 byte count of the section's data,
present from bitstream 4.1 on):

    u16 message id (7), u16 payload bytes
    i32 frame number
    marker sets:     i32 n, [size], n x (name\\0, i32 m, m x 3 f32)
    legacy markers:  i32 n, [size], n x 3 f32
    rigid bodies:    i32 n, [size], n x (i32 id, 3 f32 pos, 4 f32 qx qy qz qw,
                                         f32 mean error, i16 params; 0x01 = tracking valid)
    skeletons:       i32 n, [size], n x (i32 id, i32 b, b x rigid body)
    assets (4.1+):   i32 n, [size], n x (i32 id, i32 b, b x rigid body,
                                         i32 m, m x (i32 id, 3 f32, f32 size, i16 params, f32 residual))
    labeled markers: i32 n, [size], n x (i32 id, 3 f32, f32 size, i16 params, f32 residual)
    force plates:    i32 n, [size], n x (i32 id, i32 c, c x (i32 k, k x f32))
    devices:         i32 n, [size], n x (i32 id, i32 c, c x (i32 k, k x f32))
    suffix: u32 timecode, u32 subframe, f64 timestamp, u64 mid-exposure,
            u64 data received, u64 transmit, [4.x: u32 precision s, u32 fraction],
            i16 params, i32 end of data (0)

Commands:
    fixture --version 4.1 --out FILE   the deterministic frame the decoder's unit tests expect
    send --port P ...                  stream frames over UDP (see --help)
    selftest                           decode the fixtures with NaturalPoint's own Python
                                       depacketizer (package natnetsdk), if it is installed
"""

import argparse
import json
import socket
import struct
import sys
import time


def _section(count, payload, sizes):
    """A section: its count, the byte count from 4.1 on, then the data."""
    head = struct.pack("<i", count)
    if sizes:
        head += struct.pack("<i", len(payload))
    return head + payload


def rigid_body(rb):
    """rb: dict(id, pos (x, y, z), quat (qx, qy, qz, qw), error, valid)."""
    params = 0x01 if rb.get("valid", True) else 0x00
    return struct.pack(
        "<i3f4ffh", rb["id"], *rb["pos"], *rb["quat"], rb.get("error", 0.0), params
    )


def encode_frame(
    frame_number,
    rigid_bodies,
    version=(4, 1),
    timestamp=0.0,
    marker_sets=(),
    legacy_markers=(),
    skeletons=(),
    assets=(),
    labeled_markers=(),
    force_plates=(),
    devices=(),
    timecode=(0, 0),
    stamps=(0, 0, 0),
    precision=(0, 0),
    params=0,
):
    major, minor = version
    if major not in (3, 4):
        raise ValueError("bitstream 3.x or 4.x only")
    sizes = (major, minor) >= (4, 1)
    body = struct.pack("<i", frame_number)

    data = b""
    for name, markers in marker_sets:
        data += name.encode() + b"\0" + struct.pack("<i", len(markers))
        for m in markers:
            data += struct.pack("<3f", *m)
    body += _section(len(marker_sets), data, sizes)

    data = b"".join(struct.pack("<3f", *m) for m in legacy_markers)
    body += _section(len(legacy_markers), data, sizes)

    data = b"".join(rigid_body(rb) for rb in rigid_bodies)
    body += _section(len(rigid_bodies), data, sizes)

    data = b""
    for sid, bones in skeletons:
        data += struct.pack("<ii", sid, len(bones)) + b"".join(rigid_body(b) for b in bones)
    body += _section(len(skeletons), data, sizes)

    if sizes:
        data = b""
        for aid, bodies, markers in assets:
            data += struct.pack("<ii", aid, len(bodies)) + b"".join(rigid_body(b) for b in bodies)
            data += struct.pack("<i", len(markers))
            for mid, pos, size, mparams, residual in markers:
                data += struct.pack("<i3ffhf", mid, *pos, size, mparams, residual)
        body += _section(len(assets), data, sizes)

    data = b""
    for mid, pos, size, mparams, residual in labeled_markers:
        data += struct.pack("<i3ffhf", mid, *pos, size, mparams, residual)
    body += _section(len(labeled_markers), data, sizes)

    for group in (force_plates, devices):
        data = b""
        for did, channels in group:
            data += struct.pack("<ii", did, len(channels))
            for samples in channels:
                data += struct.pack("<i", len(samples)) + struct.pack("<%df" % len(samples), *samples)
        body += _section(len(group), data, sizes)

    body += struct.pack("<IId3Q", timecode[0], timecode[1], timestamp, *stamps)
    if major >= 4:
        body += struct.pack("<II", *precision)
    body += struct.pack("<hi", params, 0)
    if len(body) > 0xFFFF:
        raise ValueError("frame too large for one packet")
    return struct.pack("<HH", 7, len(body)) + body


# The fixture frame; natnet.rs's unit tests check exactly these values.
FIXTURE = dict(
    frame_number=4242,
    rigid_bodies=[
        dict(id=3, pos=(9.0, 9.0, 9.0), quat=(0.0, 0.0, 0.0, 1.0), error=0.0, valid=False),
        dict(id=7, pos=(0.5, 1.25, -0.75), quat=(0.5, -0.5, 0.5, 0.5), error=0.0005, valid=True),
        dict(id=11, pos=(-2.0, 0.25, 3.0), quat=(0.0, 1.0, 0.0, 0.0), error=0.001, valid=True),
    ],
    timestamp=12.5,
    marker_sets=[
        ("vehicle", [(0.1, 0.2, 0.3), (0.4, 0.5, 0.6), (0.7, 0.8, 0.9)]),
        ("all", [(1.0, 1.0, 1.0), (2.0, 2.0, 2.0), (3.0, 3.0, 3.0), (4.0, 4.0, 4.0)]),
    ],
    legacy_markers=[(5.0, 5.0, 5.0), (6.0, 6.0, 6.0)],
    # A skeleton whose bone also has id 7: only top-level rigid bodies count.
    skeletons=[
        (
            1,
            [
                dict(id=7, pos=(8.0, 8.0, 8.0), quat=(0.0, 0.0, 0.0, 1.0)),
                dict(id=1002, pos=(8.5, 8.5, 8.5), quat=(0.0, 0.0, 0.0, 1.0)),
            ],
        )
    ],
    assets=[
        (
            5,
            [dict(id=7, pos=(7.0, 7.0, 7.0), quat=(0.0, 0.0, 0.0, 1.0))],
            [(1, (0.0, 0.1, 0.2), 0.014, 0, 0.0002), (2, (0.3, 0.4, 0.5), 0.014, 1, 0.0003)],
        )
    ],
    labeled_markers=[
        ((7 << 16) | 1, (0.1, 0.2, 0.3), 0.014, 0, 0.0001),
        ((7 << 16) | 2, (0.4, 0.5, 0.6), 0.014, 2, 0.0002),
        ((7 << 16) | 3, (0.7, 0.8, 0.9), 0.014, 4, 0.0003),
    ],
    force_plates=[(1, [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])],
    devices=[(2, [[0.5, 0.25]])],
    timecode=(0x01020304, 5),
    stamps=(1_000_000, 1_000_500, 1_001_000),
    precision=(100, 200),
    params=1,
)


def parse_version(s):
    major, minor = s.split(".")
    return int(major), int(minor)


def cmd_fixture(args):
    packet = encode_frame(version=parse_version(args.version), **FIXTURE)
    with open(args.out, "wb") as f:
        f.write(packet)
    print("%s: %d bytes" % (args.out, len(packet)))


def cmd_send(args):
    version = parse_version(args.version)
    skip = {int(x) for x in args.skip.split(",") if x}
    untracked = {int(x) for x in args.untracked.split(",") if x}
    pose = [float(x) for x in args.pose.split(",")]
    if len(pose) != 7:
        sys.exit("--pose takes x,y,z,qx,qy,qz,qw")
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    period = 1.0 / args.rate
    sent = []
    start = time.monotonic()
    i = 0
    while True:
        if args.frames and i >= args.frames:
            break
        if args.duration and time.monotonic() - start >= args.duration:
            break
        number = args.start_frame + i
        # Paced on a grid so the rate holds whatever the scheduling.
        delay = start + i * period - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        i += 1
        if number in skip:
            continue
        rb = dict(id=args.rigid_body_id, pos=pose[:3], quat=pose[3:], error=0.0002,
                  valid=number not in untracked)
        other = dict(id=args.rigid_body_id + 100, pos=(1.0, 2.0, 3.0), quat=(0.0, 0.0, 0.0, 1.0))
        packet = encode_frame(number, [other, rb], version=version,
                              timestamp=args.timestamp0 + number * period,
                              stamps=(number, number, number))
        sock.sendto(packet, (args.host, args.port))
        sent.append(number)
    if args.report:
        with open(args.report, "w") as f:
            json.dump({"sent": sent, "skipped": sorted(skip), "untracked": sorted(untracked)}, f)
    print("sent %d frames" % len(sent))


def cmd_selftest(args):
    """Decodes the fixture of each version with NaturalPoint's natnetsdk depacketizer."""
    try:
        from natnetsdk.NatNetClient import NatNetClient
    except ImportError:
        sys.exit("natnetsdk is not installed (pip install -r tests/peers/requirements.txt)")
    import contextlib
    import io

    client = NatNetClient()
    unpack = client._NatNetClient__unpack_mocap_data
    for version in [(3, 0), (3, 1), (4, 0), (4, 1)]:
        packet = encode_frame(version=version, **FIXTURE)
        with contextlib.redirect_stdout(io.StringIO()):
            offset, data = unpack(packet[4:], len(packet) - 4, *version)
        # The reference reads up to the frame params, not the end-of-data tag.
        assert offset == len(packet) - 4 - 4, (version, offset, len(packet))
        assert data.prefix_data.frame_number == FIXTURE["frame_number"], version
        bodies = data.rigid_body_data.rigid_body_list
        assert [b.id_num for b in bodies] == [3, 7, 11], version
        b = bodies[1]
        assert tuple(b.pos) == (0.5, 1.25, -0.75) and tuple(b.rot) == (0.5, -0.5, 0.5, 0.5), version
        assert b.tracking_valid and not bodies[0].tracking_valid, version
        assert data.suffix_data.timestamp == 12.5, version
        assert data.suffix_data.stamp_transmit == 1_001_000, version
        print("natnetsdk decodes the %d.%d frame" % version)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("fixture", help="write the fixture frame")
    f.add_argument("--version", default="4.1")
    f.add_argument("--out", required=True)
    s = sub.add_parser("send", help="stream frames over UDP")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, required=True)
    s.add_argument("--version", default="4.1")
    s.add_argument("--rigid-body-id", type=int, default=1)
    s.add_argument("--pose", default="0,1,0,0,0,0,1", help="x,y,z,qx,qy,qz,qw in the server's frame")
    s.add_argument("--rate", type=float, default=200.0)
    s.add_argument("--frames", type=int, default=0, help="frames to send (0: use --duration)")
    s.add_argument("--duration", type=float, default=0.0, help="seconds to send for")
    s.add_argument("--start-frame", type=int, default=1000)
    s.add_argument("--timestamp0", type=float, default=100.0)
    s.add_argument("--skip", default="", help="frame numbers not to send (dropped)")
    s.add_argument("--untracked", default="", help="frame numbers sent with tracking invalid")
    s.add_argument("--report", help="JSON file listing what was sent")
    sub.add_parser("selftest", help="check the encoder against natnetsdk's decoder")
    args = p.parse_args()
    {"fixture": cmd_fixture, "send": cmd_send, "selftest": cmd_selftest}[args.cmd](args)


if __name__ == "__main__":
    main()
