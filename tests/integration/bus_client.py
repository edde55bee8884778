"""A separate process on the bus, for the cross-process tests.

``sub``: subscribes to every topic, serves the map query, declares token ``testsub``, prints READY,
then prints ``<TypeName> <sha1 of the canonical encoding>`` for each valid message it has not seen yet. Once it
has ``--expect`` different ones and the map query was answered, it declares ``testsub-done`` and stays until the
publisher has gone.
``pub``: declares ``testpub``, waits for ``testsub``, publishes one example of every topic type, queries the map,
prints its revision, then repeats the best-effort examples until ``testsub-done`` is up. Best-effort topics drop
under congestion by design (a loaded machine lost a camera frame that way); reliable ones are sent once, so their
loss still fails the test.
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
from shared.topics import MAP_QUERY, TOPICS, Delivery
from tests.shared.factories import examples, map_snapshot

SUB_TIMEOUT_S = 60.0


def digest(msg: Message) -> str:
    return hashlib.sha1(codec_for(type(msg)).encode(msg)).hexdigest()


def subscriber(bus: Bus, expect: int) -> int:
    done = threading.Event()
    lock = threading.Lock()
    seen: set[str] = set()

    def on_message(msg: Message) -> None:
        line = f"{type(msg).__name__} {digest(msg)}"
        with lock:
            if line not in seen:
                seen.add(line)
                print(line, flush=True)
            if len(seen) >= expect:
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
    deadline = time.monotonic() + SUB_TIMEOUT_S
    if not (done.wait(SUB_TIMEOUT_S) and queried.wait(max(0.0, deadline - time.monotonic()))):
        with lock:
            got = sorted(line.split()[0] for line in seen)
        summary = f"got {len(got)} of {expect} message types ({', '.join(got)}); queried: {queried.is_set()}"
        print(summary, file=sys.stderr)
        return 1
    bus.declare_alive("testsub-done")
    while "testpub" in bus.alive_services() and time.monotonic() < deadline + SUB_TIMEOUT_S:
        time.sleep(0.1)
    return 0


def publisher(bus: Bus) -> int:
    bus.declare_alive("testpub")
    if bus.wait_for_services({"testsub"}, timeout_s=10):
        print("no subscriber", file=sys.stderr)
        return 1
    by_type = {type(m): m for m in examples()}
    publishers = {}
    for topic in TOPICS:
        publishers[topic] = publisher = bus.publisher(topic)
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
    deadline = time.monotonic() + SUB_TIMEOUT_S
    while "testsub-done" not in bus.alive_services(timeout_s=0.5):
        if time.monotonic() > deadline:
            print("the subscriber never had every message", file=sys.stderr)
            return 1
        for topic, pub in publishers.items():
            if topic.delivery is not Delivery.RELIABLE:
                pub.put(by_type[topic.type])
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["sub", "pub"])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--expect", type=int, default=0)
    args = ap.parse_args()
    settings = CommonSettings(zenoh=ZenohSettings(mode="client", connect=[args.connect]))
    with Bus.open(settings) as bus:
        return subscriber(bus, args.expect) if args.role == "sub" else publisher(bus)


if __name__ == "__main__":
    sys.exit(main())
