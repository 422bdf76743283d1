"""Rebuild a scraping run's ``recording.rrd`` from its ``messages.jsonl``:
``python -m server.recording_rebuild <job directory>``.

A run's recorder starts in the background so that it never delays the run; a worker killed in the
first seconds, before its recorder had written anything, leaves no recording at all. Its messages
(every state, event and powder map, telemetry at up to 30 frames a second) are on disk: the service
runs this once the worker has gone, so the job still has a recording to open. Written atomically;
exit code 0 when it wrote one, 1 when there was nothing to record, 2 when it could not read them.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from server.replay import recorded_run
from workflows.messages import TelemetryMessage
from workflows.telemetry.rerun_recording import RerunRecorder


def rebuild(run_dir: Path, path: Path) -> int:
    """Write ``path`` from the run's messages; how many telemetry frames it holds."""
    job, scene, messages = recorded_run(run_dir)
    frames = sum(isinstance(msg, TelemetryMessage) for msg in messages)
    if frames == 0:
        return 0
    partial = path.with_name(f".{path.name}.rebuild-{os.getpid()}")
    recorder = RerunRecorder(partial, scene=scene, recording_id=str(job["id"]), name=str(job["id"]))
    try:
        for msg in messages:
            recorder.put(msg)
        recorder.close()
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return frames


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m server.recording_rebuild", description=__doc__)
    parser.add_argument("run_dir", type=Path)
    args = parser.parse_args(argv)
    try:
        frames = rebuild(args.run_dir, args.run_dir / "recording.rrd")
    except (OSError, ValueError) as err:  # NewerSchemaVersion among them
        print(f"cannot rebuild the recording of {args.run_dir}: {err}", file=sys.stderr)
        return 2
    print(f"{frames} telemetry frames")
    return 0 if frames else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
