"""The Rerun recording of a run: what it holds, read back with the installed rerun; killed and live."""

import contextlib
import math
import re
import signal
import subprocess
import time
from collections import Counter

import gymnasium as gym
import pytest
from rerun.chunk import RrdReader

from server.telemetry import free_port
from tests.telemetry.conftest import (
    RERUN_BINARY,
    column,
    frames,
    record_and_kill,
    rerun_env,
    static_entities,
    temporal_rows,
    tiny_params,
    tiny_scene,
)
from workflows.messages import EventKind, EventMessage, ResultMessage, StateMessage
from workflows.scraping.runner import run_scrape
from workflows.scripted import ScriptedScraper
from workflows.telemetry import EvaluationFeed, RerunRecorder, ScrapeScene
from workflows.telemetry import rerun_layout as paths
from workflows.telemetry.rerun_recording import TRAIL_EVERY
from workflows.training.evaluation import evaluate

# How long a closed recorder's live stream may take to send what it held: the gRPC server is a
# process of its own, and on a loaded machine (two xdist workers on two cores) 30 s was not enough.
LIVE_S = 180.0

PER_FRAME = [
    *(f"{paths.JOINTS}/panda_joint{i}" for i in range(1, 8)),
    paths.TCP,
    paths.FORCE_ARROW,
    paths.FORCE,
    paths.CONTACT,
    paths.REGION_PASS,
    paths.GOAL,
]


def test_a_run_s_recording_holds_every_frame_of_every_entity(tmp_path, run_messages):
    path = tmp_path / "recording.rrd"
    params = tiny_params()
    recorder = RerunRecorder(path, scene=ScrapeScene.for_run(params), name="tiny run")
    summary = run_scrape(params, telemetry=recorder.sink)
    recorder.close()

    steps = summary["control_steps"]
    assert recorder.frames_written == steps and recorder.dropped_total == 0
    rows = temporal_rows(path)
    for entity in PER_FRAME:
        assert rows[entity] == steps, entity
    assert rows[paths.TCP_TRAIL] == steps // TRAIL_EVERY
    # The force series: Fx, Fy, Fz, |F| and the limit, as the run measured them.
    telemetry = {f.step: f for f in frames(run_messages)}
    force = column(path, paths.FORCE, "Scalars:scalars")
    for step in (1, steps // 2, steps):
        fx, fy, fz = telemetry[step].force
        assert force[step] == pytest.approx([fx, fy, fz, math.sqrt(fx * fx + fy * fy + fz * fz), 20.0], abs=1e-9)
    # The fingers are set once; the vial is placed at the start and after each turn (one, between 2 regions).
    assert rows[f"{paths.JOINTS}/panda_finger_joint1"] == 1
    assert rows[paths.VIAL] == 2
    # The powder map at the start, then after each of the 2 passes.
    assert rows[paths.POWDER] == 3
    assert rows[paths.EVENT_LOG] == len(summary["events"])
    assert rows[paths.STATE_LOG] == sum(1 for m in run_messages if isinstance(m, StateMessage | ResultMessage))
    assert rows[paths.PROGRESS] == summary["passes_done"]
    # The robot model, the glass, the goal zone and the series styles are static.
    static = static_entities(path)
    for link in ("panda_link0", "panda_link4", "panda_hand", "scraper_blade", "scraper_handle"):
        assert f"{paths.ROBOT}/visual_geometries/{link}/visual_0" in static
    assert {"/tf_static", paths.ROBOT_BASE, paths.GLASS, paths.GOAL_ZONE, paths.FORCE} <= static
    # The default blueprint travels with the file, and the installed rerun verifies it.
    assert RrdReader(path).blueprints()
    verified = subprocess.run(
        [RERUN_BINARY, "rrd", "verify", path], env=rerun_env(tmp_path), capture_output=True, text=True, timeout=120
    )
    assert verified.returncode == 0, verified.stderr


def _quaternion_product(a, b):
    """(x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]


def test_the_joint_transforms_follow_the_run_s_joint_angles(tmp_path, run_messages):
    path = tmp_path / "recording.rrd"
    recorder = RerunRecorder(path, scene=tiny_scene())
    for msg in run_messages:
        recorder.sink(msg)
    recorder.close()
    run_frames = frames(run_messages)
    recorded = {
        step: q[0] for step, q in column(path, f"{paths.JOINTS}/panda_joint4", "Transform3D:quaternion").items()
    }
    assert sorted(recorded) == [f.step for f in run_frames]
    # panda_joint4 (pybullet_data's panda.urdf): origin rpy (pi/2, 0, 0), turning about its z axis.
    origin = [math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4)]
    for frame in (run_frames[0], run_frames[len(run_frames) // 2], run_frames[-1]):
        angle = frame.joints[3]
        expected = _quaternion_product(origin, [0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)])
        assert recorded[frame.step] == pytest.approx(expected, abs=1e-5)
    assert run_frames[0].joints[3] != pytest.approx(run_frames[-1].joints[3], abs=1e-3)  # the arm did move


def test_events_are_logged_at_their_kind_s_severity(tmp_path, run_messages):
    """A stuck scraper is an error, a force limit a warning, a vial turned is news: as the
    vocabulary says, with no list of its own in the recorder."""
    path = tmp_path / "recording.rrd"
    recorder = RerunRecorder(path, scene=tiny_scene())
    for kind in (EventKind.vial_rotated, EventKind.force_limit, EventKind.stuck):
        recorder.sink(EventMessage(kind=kind, message=f"a {kind.value} event", sim_time=1.0))
    recorder.close()
    levels = {}
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == paths.EVENT_LOG:
            batch = chunk.to_record_batch()  # (its log_time column does not convert to Python)
            texts, kinds = (batch.column(f"TextLog:{name}").to_pylist() for name in ("text", "level"))
            for text, level in zip(texts, kinds, strict=True):
                levels[text[0].split(":")[0]] = level[0]
    assert levels == {"vial_rotated": "INFO", "force_limit": "WARN", "stuck": "ERROR"}


def test_evaluation_episodes_are_recorded_with_their_reward_and_goal(tmp_path):
    path = tmp_path / "evaluation.rrd"
    env = gym.make("scrapelab/PandaScrape-v0")
    recorder = RerunRecorder(path, scene=ScrapeScene(env.unwrapped.spec_))
    feed = EvaluationFeed(recorder.sink, episodes=2)
    result = evaluate(ScriptedScraper(env.unwrapped.spec_), env, episodes=2, observer=feed)
    env.close()
    recorder.close()
    steps = sum(e["length"] for e in result.per_episode)
    rows = temporal_rows(path)
    assert rows[paths.REWARD] == steps and rows[paths.GOAL] == steps and rows[paths.FORCE] == steps
    assert rows[paths.EVENT_LOG] == 2  # one episode_end each
    assert rows[paths.REGION_PASS] == steps  # the episode, as the pass


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # the footer is what a killed writer leaves out
def test_the_recording_of_a_killed_run_still_opens(tmp_path):
    path = tmp_path / "killed.rrd"
    step, flushed = record_and_kill(path)  # mid-run, once some frames have been written and flushed

    rows = temporal_rows(path)
    assert flushed <= rows[paths.FORCE] <= step
    assert rows[f"{paths.JOINTS}/panda_joint1"] >= 100
    assert f"{paths.ROBOT}/visual_geometries/panda_link1/visual_0" in static_entities(path)
    printed = subprocess.run(
        [RERUN_BINARY, "rrd", "print", path], env=rerun_env(tmp_path), capture_output=True, text=True, timeout=120
    )
    assert printed.returncode == 0, printed.stderr
    assert paths.FORCE in printed.stdout


def start_grpc_server(tmp_path, received, port: int = 0) -> tuple[subprocess.Popen, int]:
    """A Rerun gRPC server saving what it receives to ``received``; port 0: one it picks itself
    (a port chosen here could be taken by another process before the server binds it)."""
    server = subprocess.Popen(
        [RERUN_BINARY, "--serve-grpc", "--port", str(port), "--save", received],
        env=rerun_env(tmp_path),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert server.stderr is not None
    seen = []
    for line in server.stderr:  # until it listens
        seen.append(line)
        if found := re.search(r"Listening for gRPC connections on [^ ]*:(\d+)", line):
            return server, int(found[1])
    server.wait(timeout=30)
    raise AssertionError(f"the Rerun server exited ({server.returncode}) without listening: {''.join(seen)[-2000:]}")


def stop_grpc_server(server: subprocess.Popen) -> None:
    server.send_signal(signal.SIGINT)
    server.wait(timeout=30)


def received_rows(received, steps: int, timeout_s: float = 30.0) -> Counter:
    """The server's saved rows once the force and the last joint have a row for each of ``steps``
    (what it has received it writes a moment later; a server stopped at once loses that), or what
    it holds after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    rows: Counter = Counter()
    while time.monotonic() < deadline:
        with contextlib.suppress(Exception):  # not created yet, or its last message half written
            rows = temporal_rows(received)
            if min(rows[paths.FORCE], rows[f"{paths.JOINTS}/panda_joint7"]) >= steps:
                break
        time.sleep(0.2)
    return rows


def record_a_live_run(tmp_path, port: int, **options) -> tuple[RerunRecorder, dict]:
    """A tiny run recorded to ``file.rrd`` and streamed to a gRPC server on ``port``; closed."""
    params = tiny_params()
    recorder = RerunRecorder(
        tmp_path / "file.rrd",
        scene=ScrapeScene.for_run(params),
        grpc_url=f"rerun+http://127.0.0.1:{port}/proxy",
        **options,
    )
    summary = run_scrape(params, telemetry=recorder.sink)
    recorder.close()
    return recorder, summary


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # `rerun --save` writes a plain stream
def test_a_run_streams_live_to_a_grpc_server_and_to_its_file_at_once(tmp_path):
    received = tmp_path / "received.rrd"
    server, port = start_grpc_server(tmp_path, received)
    try:
        recorder, summary = record_a_live_run(tmp_path, port)
        # close() does not wait for the live stream (a server that went away must not hold up the
        # run); a viewer stays up, this server is stopped next, so wait until the stream has sent all.
        assert recorder.wait_for_live(timeout_s=LIVE_S), f"the gRPC stream was still sending after {LIVE_S:.0f} s"
        assert recorder.live_state == "sent"
        streamed = received_rows(received, summary["control_steps"])
    finally:
        stop_grpc_server(server)
    filed = temporal_rows(tmp_path / "file.rrd")
    assert streamed[paths.FORCE] == filed[paths.FORCE] == summary["control_steps"]
    assert streamed[f"{paths.JOINTS}/panda_joint7"] == summary["control_steps"]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_a_viewer_that_comes_up_after_the_run_has_ended_still_gets_all_of_it(tmp_path):
    """The service's viewer may still be starting (or restarting) when a run begins: what the run
    logged meanwhile waits for it, its static scene included, for up to ``live_connect_s``."""
    port = free_port()
    recorder, summary = record_a_live_run(tmp_path, port, live_connect_s=60)
    assert recorder.live_state == "connecting"
    received = tmp_path / "received.rrd"
    server, _ = start_grpc_server(tmp_path, received, port=port)
    try:
        assert recorder.wait_for_live(timeout_s=LIVE_S), f"the gRPC stream was still sending after {LIVE_S:.0f} s"
        assert recorder.live_state == "sent"
        streamed = received_rows(received, summary["control_steps"])
    finally:
        stop_grpc_server(server)
    assert streamed[paths.FORCE] == summary["control_steps"]
    assert f"{paths.ROBOT}/visual_geometries/panda_link1/visual_0" in static_entities(received)


def test_a_missing_grpc_server_holds_up_neither_the_run_nor_the_file(tmp_path):
    recorder, summary = record_a_live_run(tmp_path, free_port(), live_connect_s=2)
    assert summary["state"] == "succeeded"
    assert temporal_rows(tmp_path / "file.rrd")[paths.FORCE] == summary["control_steps"]
    assert recorder.wait_for_live(timeout_s=LIVE_S), (
        f"the live stream was still waiting for its server after {LIVE_S:.0f} s"
    )
    assert recorder.live_state == "gave up"  # and what it held for the server is let go
