"""What the benchmarks that run the whole stack share: their two errors and the guarded run that stops every
service on Ctrl-C, SIGTERM or a failed service, then writes the JSON and the plot."""

from __future__ import annotations

import argparse
import json
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any


class StackError(RuntimeError):
    """A service did not start or died; the message holds the tail of its log."""


class Interrupted(Exception):
    """The run is stopping (Ctrl-C, or another stack failed): a job ends at its next check."""


def run_guarded(
    run: Callable[[argparse.Namespace, Path], dict[str, Any]],
    args: argparse.Namespace,
    log_dir: Path,
    plot: Callable[[dict[str, Any], Path], None],
    say: Callable[[str], None],
) -> dict[str, Any] | int:
    """``run(args, log_dir)``, then ``args.out`` and its plot beside it; the exit code instead when the run
    was interrupted (130) or a service failed (1). ``run`` stops its services itself on the way out."""

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # even when started with SIGINT ignored (nohup, &)
    try:
        result = run(args, log_dir)
    except (KeyboardInterrupt, Interrupted):
        say(f"interrupted; every service stopped; logs in {log_dir}")
        return 130
    except StackError as e:
        say(f"a service failed: {e}\nlogs in {log_dir}")
        return 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    plot(result, args.out.with_suffix(".png"))
    return result
