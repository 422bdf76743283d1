"""``scrapelab scrape`` across a process boundary: JSON-lines messages out, commands in."""

import json
import subprocess
import sys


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
        assert msg["v"] == 1 and "t" in msg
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
    result = seen[-1]["summary"]
    assert result["state"] == "succeeded" and any(e["kind"] == "reset" and e["by"] == "carol" for e in result["events"])
    assert json.loads((tmp_path / "summary.json").read_text())["state"] == "succeeded"


def test_scrape_command_for_people_reports_the_result(tmp_path):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "scrapelab.cli",
            "scrape",
            "--policy",
            "scripted",
            "--regions",
            "2",
            "--passes",
            "1",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        stdin=subprocess.DEVNULL,
    )
    assert done.returncode == 0, done.stderr
    assert "region 1 of 2" in done.stdout and "succeeded" in done.stdout and "powder recovered" in done.stdout


def test_scrape_command_refuses_bad_parameters_with_exit_code_2(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "scrapelab.cli", "scrape", "--regions", "2", "--stuck", "7:0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2 and "outside the run" in done.stderr and "Traceback" not in done.stderr
