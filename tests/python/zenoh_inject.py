"""Puts a corrupted weight blob on a run's Zenoh policy key, as anyone on the network could.

Usage: zenoh_inject.py ENDPOINT KEY

Connects to ENDPOINT (a Zenoh peer: the learner side of `advice bridge`) as a client, takes
the newest blob from the bridge's queryable on KEY, flips one byte in its middle and puts the
result on KEY. Prints what it sent as JSON. Written against Zenoh's Python binding, not the
project's code.
"""
import json
import sys
import time

import zenoh


def main() -> None:
    endpoint, key = sys.argv[1], sys.argv[2]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        blob = None
        for _ in range(50):
            for reply in session.get(key, timeout=2.0):
                if reply.ok is not None:
                    blob = bytearray(reply.ok.payload.to_bytes())
            if blob:
                break
            time.sleep(0.1)
        if not blob:
            sys.exit(f"no blob on {key} to corrupt")
        blob[len(blob) // 2] ^= 0x40
        session.put(key, bytes(blob))
        time.sleep(0.5)  # let the put leave before the session closes
        print(json.dumps({"key": key, "bytes": len(blob), "flipped": len(blob) // 2}))


if __name__ == "__main__":
    main()
