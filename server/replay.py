"""A viser replay of a finished scraping run: ``python -m server.replay <job directory> --port P``.

Reads the run's ``messages.jsonl`` (its telemetry frames, powder maps and events) and serves the
same 3D view as the live one, with a time slider, until it is stopped.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from workflows.scraping.params import ScrapeParams
from workflows.telemetry.messages import load_messages
from workflows.telemetry.viser_view import replay_for_scrape


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m server.replay", description=__doc__)
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    args = parser.parse_args(argv)
    job = json.loads((args.run_dir / "job.json").read_text())
    params = ScrapeParams.model_validate(job["params"])
    replay = replay_for_scrape(params, load_messages(args.run_dir / "messages.jsonl"), host=args.host, port=args.port)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    done.wait()
    replay.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
