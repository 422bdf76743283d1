"""``scrapelab scrape`` across a process boundary: JSON-lines messages out, commands in."""

import json
import subprocess
import sys

import pytest

from tests.cli.conftest import run_cli
from workflows.messages import SCHEMA_VERSION, parse_message

# The scrape command as a process, supervised over its protocol.
pytestmark = pytest.mark.process


def test_a_supervisor_process_resets_a_stuck_run_over_the_protocol(tmp_path):
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scrapelab.cli",
            "scrape",
            "--protocol",
            "--regions",
            "2",
            "--passes",
            "1",
            "--stuck",
            "1:0",
            "--out",
            str(tmp_path),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert process.stdin is not None and process.stdout is not None
    seen = []
    for line in process.stdout:
        msg = json.loads(line)
        assert msg["v"] == SCHEMA_VERSION and "t" in msg
        parse_message(msg)  # every line is a message of the vocabulary
        seen.append(msg)
        if msg["type"] == "state" and msg["state"] == "needs_attention":
            process.stdin.write("this is not json\n")  # a bad command is reported, not fatal
            process.stdin.write(json.dumps({"cmd": "reset", "by": "carol"}) + "\n")
            process.stdin.flush()
        if msg["type"] == "result":
            break
    process.stdin.close()
    assert process.wait(timeout=60) == 0
    kinds = {m["type"] for m in seen}
    assert {"state", "event", "progress", "telemetry", "powder", "result"} <= kinds
    assert any(m["type"] == "event" and m["kind"] == "bad_command" for m in seen)
    assert any(m["type"] == "event" and m["kind"] == "reset" and m["by"] == "carol" for m in seen)
    # One result, the same as a service job's: its state, its reason and the compact summary.
    [result] = [m for m in seen if m["type"] == "result"]
    assert result["state"] == "succeeded" and result["summary"]["passes_done"] == 2
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["state"] == "succeeded"
    assert any(e["kind"] == "reset" and e["by"] == "carol" for e in summary["events"])


def test_scrape_command_for_people_reports_the_result(tmp_path):
    done = run_cli("scrape", "--policy", "scripted", "--regions", "2", "--passes", "1", "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    assert "region 1 of 2" in done.stdout and "succeeded" in done.stdout and "powder recovered" in done.stdout


def test_scrape_command_refuses_bad_parameters_with_exit_code_2(tmp_path):
    done = run_cli("scrape", "--regions", "2", "--stuck", "7:0", "--out", str(tmp_path))
    assert done.returncode == 2 and "outside the run" in done.stderr and "Traceback" not in done.stderr
