"""Prints a rig's tracked states from another host: a Zenoh client of pushq-bridge
(docs/bridge.md). The rig's bridge puts each ``TrackedState`` on the key
``pushq/<rig>/state`` as the exact bytes of docs/messages.md, which ``pushq.TrackedState``
decodes.

    python python/zenoh_states.py --connect tcp/10.77.0.1:7447 --rig r1 --count 20

One line per state: ``frame_seq ball_count tool_found tool_x_mm tool_y_mm`` and then
``x_mm y_mm`` of each tracked ball. Needs the PyPI package ``eclipse-zenoh`` of the Rust
side's version (1.10.x) and python/pushq.py beside this file (which imports ``iceoryx2``).
Exits 1 with one line if no state comes within ``--timeout-s``.
"""

import argparse
import ctypes
import json
import os
import sys
import time

import zenoh

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pushq  # noqa: E402  (the folder above is put on the path first)

SIZE = ctypes.sizeof(pushq.TrackedState)  # 2672


def session_config(connect):
    """Zenoh as the bridge itself runs it: a peer that dials exactly ``connect``, listens
    nowhere and scouts for nobody."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


def line(state):
    tool_found = 1 if state.flags & pushq.TrackedState.TOOL_FOUND else 0
    words = [str(state.frame_seq), str(state.ball_count), str(tool_found),
             f"{state.tool.mm[0]:.3f}", f"{state.tool.mm[1]:.3f}"]
    for ball in state.balls[:state.ball_count]:
        words += [f"{ball.mm[0]:.3f}", f"{ball.mm[1]:.3f}"]
    return " ".join(words)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--connect", required=True, help="the rig bridge's endpoint, tcp/IP:PORT")
    ap.add_argument("--rig", default="rig", help="the bridges' --rig (default rig)")
    ap.add_argument("--count", type=int, default=0, help="stop after N states (0 = never)")
    ap.add_argument("--timeout-s", type=float, default=20.0,
                    help="give up if no state came for this long (default 20)")
    args = ap.parse_args()

    key = f"pushq/{args.rig}/state"
    with zenoh.open(session_config(args.connect)) as session:
        subscriber = session.declare_subscriber(key)
        printed, last = 0, time.monotonic()
        while args.count == 0 or printed < args.count:
            sample = subscriber.try_recv()
            if sample is None:
                if time.monotonic() - last > args.timeout_s:
                    print(f"zenoh_states: no state on {key} from {args.connect} in "
                          f"{args.timeout_s} s", file=sys.stderr)
                    return 1
                time.sleep(0.005)
                continue
            payload = sample.payload.to_bytes()
            if len(payload) != SIZE:
                print(f"zenoh_states: {key}: payload of {len(payload)} bytes, expected "
                      f"{SIZE} (docs/messages.md)", file=sys.stderr)
                return 1
            print(line(pushq.TrackedState.from_buffer_copy(payload)), flush=True)
            printed, last = printed + 1, time.monotonic()
    return 0


if __name__ == "__main__":
    sys.exit(main())
