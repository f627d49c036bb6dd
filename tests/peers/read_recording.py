#!/usr/bin/env python3
"""Reads a quad-ilc recording.mcap with the Python `mcap` reader (Foxglove's
own library, not this project's code) and prints what tests/recording_py.rs
checks, as one JSON object on stdout:

- "channels": topic -> [schema name, schema encoding, message encoding];
- "messages": topic -> number of messages;
- "statistics": the message count of the summary's Statistics record;
- "measured": the /learner/status messages with `measured` set
  (iteration, coefficient_norms_m, peak_error_m), in file order;
- "pose_mismatches": /vehicle/pose messages whose position differs from the
  /vehicle/state message of the same log time, compared in single precision
  (expected 0);
- "pose_ticks": the ticks of the /vehicle/state messages that have a
  /vehicle/pose at the same log time;
- "first_state": tick, time_s and position of the first /vehicle/state.

Floats are printed with repr (shortest round trip), so they compare exactly.

usage: read_recording.py RECORDING.mcap
"""
import json
import struct
import sys

from mcap.decoder import DecoderFactory
from mcap.reader import make_reader


def factories():
    """Foxglove's protobuf decoder: each message by the FileDescriptorSet its
    channel's schema carries, as a dict with the proto field names (64-bit
    integers are strings there, as protobuf's JSON mapping has them)."""
    from google.protobuf.json_format import MessageToDict
    from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoder

    class Protobuf(DecoderFactory):
        def __init__(self):
            self.inner = ProtobufDecoder()

        def decoder_for(self, message_encoding, schema):
            d = self.inner.decoder_for(message_encoding, schema)
            if d is None:
                return None
            return lambda data: MessageToDict(
                d(data),
                preserving_proto_field_name=True,
                always_print_fields_with_no_presence=True,
            )

    return [Protobuf()]


def f32(values):
    """Values as single-precision numbers: the samples' positions are protobuf
    `float`s (which the decoder prints in their shortest form), the poses'
    `double`s holding the same single-precision values."""
    return tuple(struct.unpack("<f", struct.pack("<f", v))[0] for v in values)


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__.strip().splitlines()[-1])
    channels, counts, measured = {}, {}, []
    states, ticks, poses = {}, {}, []
    first_state = None
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=factories())
        summary = reader.get_summary()
        for schema, channel, message, value in reader.iter_decoded_messages(
            log_time_order=False
        ):
            topic = channel.topic
            channels.setdefault(
                topic, [schema.name, schema.encoding, channel.message_encoding]
            )
            counts[topic] = counts.get(topic, 0) + 1
            if topic == "/vehicle/state":
                p = value["position"]
                states[message.log_time] = f32((p["x"], p["y"], p["z"]))
                ticks[message.log_time] = int(value["header"]["tick"])
                if first_state is None:
                    h = value["header"]
                    first_state = {
                        "tick": int(h["tick"]),
                        "time_s": h["time_s"],
                        "position": [p["x"], p["y"], p["z"]],
                    }
            elif topic == "/vehicle/pose":
                p = value["pose"]["position"]
                poses.append((message.log_time, f32((p["x"], p["y"], p["z"]))))
            elif topic == "/learner/status" and value["measured"]:
                measured.append(
                    {
                        "iteration": int(value["iteration"]),
                        "coefficient_norms_m": value["coefficient_norms_m"],
                        "peak_error_m": value["peak_error_m"],
                    }
                )
    mismatches = sum(1 for t, p in poses if states.get(t) != p)
    pose_ticks = sorted(ticks[t] for t, _ in poses if t in ticks)
    json.dump(
        {
            "channels": channels,
            "messages": counts,
            "statistics": summary.statistics.message_count,
            "measured": measured,
            "pose_mismatches": mismatches,
            "pose_ticks": pose_ticks,
            "first_state": first_state,
        },
        sys.stdout,
    )
    print()


if __name__ == "__main__":
    main()
