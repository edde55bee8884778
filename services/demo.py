"""``timesight demo``: start the whole stack as separate processes and report its status.

Starts a router, the simulated robot, perception, mapstore and planner; waits for every service's
liveliness token; prints what is up and where the logs are. With ``--keep`` it runs until Ctrl-C.
Every child is stopped on exit, whatever the reason.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

from services.supervisor import Supervisor, free_port, wait_for_port
from shared.bus import Bus
from shared.config import CommonSettings, ZenohSettings
from shared.lifecycle import setup_logging, stop_on_signals

SERVICES = ("sim", "perception", "mapstore", "planner")
log = logging.getLogger("timesight.demo")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default="apartment", help="world to simulate (apartment, office, hospital)")
    parser.add_argument("--instruction", default="bring me the blue bottle from the kitchen", help="task to run")
    parser.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
    parser.add_argument("--robot", default="r1", help="robot id")
    parser.add_argument("--logs", type=Path, help="folder for the services' logs (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the stack running until Ctrl-C")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for the services")


def main(args: argparse.Namespace) -> int:
    setup_logging("info")
    stop = stop_on_signals()
    port = args.port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log_dir = args.logs or Path(tempfile.mkdtemp(prefix="timesight-demo-"))
    common = ["--connect", endpoint, "--robot", args.robot]
    with Supervisor(log_dir) as sup:
        sup.start("router", ["router", "--listen", endpoint])
        if not wait_for_port(port, 15):
            print(f"the router did not start; see {log_dir / 'router.log'}", file=sys.stderr)
            return 1
        sup.start("sim", ["sim", *common, "--world", args.world])
        for name in SERVICES[1:]:
            sup.start(name, [name, *common])
        settings = CommonSettings(robot=args.robot, zenoh=ZenohSettings(mode="client", connect=[endpoint]))
        with Bus.open(settings) as bus:
            deadline = time.monotonic() + args.timeout
            missing = set(SERVICES)
            while missing and time.monotonic() < deadline and not stop.is_set() and not sup.dead():
                missing = bus.wait_for_services(set(SERVICES), 1.0)
            print(f"\ntimesight demo: router {endpoint}, robot {args.robot}, world {args.world}, logs {log_dir}")
            for name in SERVICES:
                print(f"  {name:<11} {'up' if name not in missing else 'NOT UP'}")
            for child in sup.dead():
                print(f"\n{child.name} exited with {child.popen.returncode}:\n{child.tail()}", file=sys.stderr)
            if missing:
                return 1
            if args.keep:
                print("\nrunning; Ctrl-C stops every process")
                while not stop.is_set() and not sup.dead():
                    stop.wait(1.0)
    return 0
