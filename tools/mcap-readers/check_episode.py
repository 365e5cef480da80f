#!/usr/bin/env python3
"""Opens TacWAM episodes with the public `mcap` Python reader and decodes every channel with
`mcap-protobuf-support` (descriptors from the file only), then checks Foxglove's conventions.

    python3 -m venv /tmp/mcapenv && /tmp/mcapenv/bin/pip install mcap mcap-protobuf-support
    /tmp/mcapenv/bin/python tools/mcap-readers/check_episode.py runs/demos/*.mcap

Exits 0 when every message decodes and /joint_states, /tf carry what Foxglove expects.
"""

import sys
from collections import Counter

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def check(path: str) -> list[str]:
    errors = []
    counts = Counter()
    frames = set()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        clock = meta.get("tacwam.episode", {}).get("clock")
        if clock not in ("episode", "unix"):
            errors.append(f"metadata clock = {clock!r}")
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            if channel.topic == "/joint_states":
                names = [j.name for j in decoded.joints]
                if names[:6] != [f"joint{i}" for i in range(1, 7)]:
                    errors.append(f"/joint_states names {names}")
            elif channel.topic == "/tf":
                for t in decoded.transforms:
                    frames.add(t.child_frame_id)
                    frames.add(t.parent_frame_id)
            elif hasattr(decoded, "frame_id"):
                frames.add(decoded.frame_id)
        schemas = {s.name: s for s in reader.get_summary().schemas.values()}
    for need in ("foxglove.JointStates", "foxglove.FrameTransforms", "foxglove.RawImage", "tacwam.TactileField"):
        if need not in schemas:
            errors.append(f"schema {need} missing")
    for name in ("tacwam.TactileField", "tacwam.JointState", "tacwam.JointCommand"):
        from google.protobuf import descriptor_pb2

        fds = descriptor_pb2.FileDescriptorSet.FromString(schemas[name].data)
        files = [f.name for f in fds.file]
        if files != [name.replace(".", "/") + ".proto"]:
            errors.append(f"{name} embeds {files}")
    for need in ("base_link", "link6", "tactile_left", "tactile_right", "camera_overhead", "camera_wrist"):
        if need not in frames:
            errors.append(f"frame {need} has no transform")
    if counts["/joint_states"] == 0 or counts["/joint_states"] != counts["/joint_state"]:
        errors.append(f"/joint_states {counts['/joint_states']} vs /joint_state {counts['/joint_state']}")
    print(f"{path}: clock {clock}, " + ", ".join(f"{t} {n}" for t, n in sorted(counts.items())))
    return errors


def main() -> int:
    bad = 0
    for path in sys.argv[1:]:
        for e in check(path):
            print(f"  ERROR {e}")
            bad += 1
    print("OK" if bad == 0 else f"FAIL: {bad} problems")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
