"""A viser replay of a finished scraping run: ``python -m server.replay <job directory> --port P``.

Reads the run's ``messages.jsonl`` (its telemetry frames, powder maps and events, through
:func:`workflows.telemetry.messages.load_messages`: jobs recorded by older versions replay too)
and serves the same 3D view as the live one, with a time slider, until it is stopped (SIGTERM) or,
with ``--until-stdin-closes``, until its standard input ends: the service starts it so, holding the
pipe's other end, so that a replay never outlives the service, however the service ends. With
``--idle-exit S`` it ends once no browser has been connected for S seconds (a replay holds a few
hundred MB): the service starts a new one when the view is asked for again.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from server.jobs import channel
from workflows.messages import Message
from workflows.scraping.params import ScrapeParams
from workflows.telemetry.messages import load_messages
from workflows.telemetry.scene import ScrapeScene


def recorded_run(run_dir: Path) -> tuple[dict[str, Any], ScrapeScene, list[Message]]:
    """A finished scraping run's job record, what its views draw and its messages; raises
    ValueError (NewerSchemaVersion too) or OSError saying what is wrong."""
    job = channel.read_job_file(run_dir)
    if job["kind"] != "scrape":
        raise ValueError(f"{run_dir}: a {job['kind']} job, not a scraping run")
    scene = ScrapeScene.for_run(ScrapeParams.model_validate(job["params"]))
    return job, scene, load_messages(run_dir / channel.MESSAGES)


def main(argv: list[str]) -> int:
    from workflows.telemetry.viser_view import ViserReplay  # viser: only for a replay (recording_rebuild needs none)

    parser = argparse.ArgumentParser(prog="python -m server.replay", description=__doc__)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--until-stdin-closes", action="store_true", help="stop when standard input ends")
    parser.add_argument(
        "--idle-exit", type=float, default=None, metavar="S", help="stop after S seconds without a connected browser"
    )
    args = parser.parse_args(argv)
    try:
        _, scene, messages = recorded_run(args.run_dir)
    except (OSError, ValueError) as err:  # NewerSchemaVersion among them
        print(f"cannot replay {args.run_dir}: {err}", file=sys.stderr)
        return 2
    replay = ViserReplay(messages, scene, host=args.host, port=args.port)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    if args.until_stdin_closes:
        threading.Thread(target=_set_at_end_of_input, args=(done,), name="stdin-watch", daemon=True).start()
    if args.idle_exit is not None:
        watch = (done, lambda: len(replay.server.get_clients()), args.idle_exit)
        threading.Thread(target=_set_when_idle, args=watch, name="idle-watch", daemon=True).start()
    done.wait()
    replay.close()
    return 0


def _set_when_idle(done: threading.Event, clients: Callable[[], int], idle_s: float) -> None:
    """Set ``done`` once ``clients()`` has been 0 for ``idle_s`` seconds (from the start, too)."""
    last_seen = time.monotonic()
    while not done.wait(min(1.0, idle_s / 4)):
        if clients() > 0:
            last_seen = time.monotonic()
        elif time.monotonic() - last_seen >= idle_s:
            print(f"no browser for {idle_s:g} s: the replay ends", file=sys.stderr)
            done.set()


def _set_at_end_of_input(done: threading.Event) -> None:
    while sys.stdin.buffer.read(4096):
        pass
    done.set()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
