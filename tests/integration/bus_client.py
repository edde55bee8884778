"""A separate process on the bus, for the cross-process tests.

``sub``: subscribes to every topic, serves the map query, declares token ``testsub``, prints READY,
then prints ``<TypeName> <sha1 of the canonical encoding>`` for each valid message until it has ``--expect`` of them.
``pub``: waits for ``testsub``, publishes one example of every topic type, queries the map, prints its revision.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import threading
import time

from shared.bus import Bus, BusError, codec_for
from shared.config import CommonSettings, ZenohSettings
from shared.messages import Message
from shared.topics import MAP_QUERY, TOPICS
from tests.shared.factories import examples, map_snapshot


def digest(msg: Message) -> str:
    return hashlib.sha1(codec_for(type(msg)).encode(msg)).hexdigest()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["sub", "pub"])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--expect", type=int, default=0)
    args = ap.parse_args()
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[args.connect]))
    with Bus.open(settings) as bus:
        if args.role == "sub":
            done = threading.Event()
            lock = threading.Lock()
            seen: list[str] = []

            def on_message(msg: Message) -> None:
                with lock:
                    seen.append(f"{type(msg).__name__} {digest(msg)}")
                    print(seen[-1], flush=True)
                    if len(seen) >= args.expect:
                        done.set()

            queried = threading.Event()

            def answer(params: object) -> object:
                queried.set()
                return map_snapshot()

            for topic in TOPICS:
                bus.subscribe(topic, on_message)
            bus.serve(MAP_QUERY, answer)  # type: ignore[arg-type]
            bus.declare_alive("testsub")
            print("READY", flush=True)
            # Stay until every message arrived and the publisher's query was answered.
            return 0 if done.wait(30) and queried.wait(30) else 1
        missing = bus.wait_for_services({"testsub"}, timeout_s=10)
        if missing:
            print("no subscriber", file=sys.stderr)
            return 1
        by_type = {type(m): m for m in examples()}
        for topic in TOPICS:
            publisher = bus.publisher(topic)
            if not publisher.wait_matched(15):
                print(f"no subscriber matches {publisher.key}", file=sys.stderr)
                return 1
            publisher.put(by_type[topic.type])
        # The queryable's declaration may still be on its way through the router on a loaded machine.
        deadline = time.monotonic() + 15
        while True:
            try:
                print(f"REVISION {bus.query(MAP_QUERY).revision}", flush=True)
                break
            except BusError:
                if time.monotonic() > deadline:
                    raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
