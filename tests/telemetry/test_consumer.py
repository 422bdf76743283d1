"""Telemetry never holds up the run: a stalled consumer loses frames, not time; hosting in a child."""

import os
import signal
import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
import rerun as rr

from tests.telemetry.conftest import RERUN_BINARY, frames, rerun_env, temporal_rows, tiny_params, tiny_scene
from workflows.messages import Message
from workflows.protocols import fan_out
from workflows.scraping.runner import run_scrape
from workflows.telemetry import BackgroundConsumer
from workflows.telemetry import rerun_layout as paths
from workflows.telemetry.scene import ROBOT_BASE
from workflows.telemetry.subprocess_host import RECORDER, SubprocessConsumer


class Stalled(BackgroundConsumer):
    """A consumer stuck on its first batch (a hung viewer, a full disk) until released."""

    def __init__(self) -> None:
        super().__init__(name="stalled", max_queue=20)
        self.release = threading.Event()
        self.start()

    def handle(self, batch):
        self.release.wait()


def test_a_stalled_consumer_does_not_stall_the_run():
    stalled = Stalled()
    sunk: list[Message] = []
    summary = run_scrape(tiny_params(), telemetry=fan_out([stalled.sink, sunk.append]))
    assert summary["state"] == "succeeded" and summary["passes_done"] == 2
    assert stalled.dropped["telemetry"] > 0  # frames were dropped while it hung, the run went on
    stalled.release.set()
    stalled.close()
    assert stalled.handled + stalled.dropped_total == len(sunk)


def test_a_consumer_that_raises_is_logged_and_the_run_goes_on(caplog):
    class Broken(BackgroundConsumer):
        def handle(self, batch):
            raise RuntimeError("viewer crashed")

    broken = Broken(name="broken")
    broken.start()
    summary = run_scrape(tiny_params(), telemetry=broken.sink)
    broken.close()
    assert summary["state"] == "succeeded" and broken.errors > 0
    assert "viewer crashed" in caplog.text


def _matrix(transform) -> np.ndarray:
    """4x4 matrix of a rerun Transform3D (translation and xyzw quaternion)."""
    x, y, z, w = transform.quaternion.as_arrow_array()[0].values.to_numpy()
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = transform.translation.as_arrow_array()[0].values.to_numpy()
    return matrix


def test_the_drawn_robot_stands_where_the_simulated_one_does(run_messages):
    """The URDF placed at ROBOT_BASE and moved by a frame's joint angles puts the blade tip where the
    simulation reported the TCP: the robot, the trail and the vial are drawn in one frame."""
    scene = tiny_scene()
    tree = rr.urdf.UrdfTree.from_file_path(scene.urdf)
    chain = [f"panda_joint{i}" for i in range(1, 9)] + ["panda_hand_joint", "scraper_grasp"]
    chain += ["scraper_blade_joint", "scraper_tcp"]
    run_frames = frames(run_messages)
    for frame in (run_frames[0], run_frames[-1]):
        pose = np.eye(4)
        pose[:3, 3] = ROBOT_BASE
        for name in chain:
            joint = tree.get_joint_by_name(name)
            angle = frame.joints[int(name[-1]) - 1] if name[:-1] == "panda_joint" and name[-1] < "8" else 0.0
            pose = pose @ _matrix(joint.compute_transform(angle, clamp=False))
        assert pose[:3, 3] == pytest.approx(frame.tcp, abs=1e-4)


def test_the_powder_cells_lie_on_the_inner_wall_at_their_sector_s_angle():
    params = tiny_params()
    centres = tiny_scene().powder_centres().reshape(params.powder.sectors, params.powder.bands, 3)
    angles = np.arctan2(centres[:, 0, 1], centres[:, 0, 0]) % (2 * np.pi)
    assert np.allclose(angles, np.arange(params.powder.sectors) * 2 * np.pi / params.powder.sectors)
    assert np.allclose(np.hypot(centres[..., 0], centres[..., 1]), params.vial.inner_radius, atol=5e-4)


def test_every_goal_of_a_run_lies_in_the_drawn_goal_zone(run_messages):
    centre, half = tiny_scene().goal_zone()
    goals = np.array([f.goal for f in frames(run_messages)])
    assert len(np.unique(goals, axis=0)) == 2  # one per pass
    assert np.all(np.abs(goals - centre) <= half + 1e-4)


def test_a_recorder_in_a_child_process_records_the_run(tmp_path):
    params = tiny_params()
    path = tmp_path / "recording.rrd"
    recorder = SubprocessConsumer(RECORDER, path, scene=tiny_scene())
    assert recorder.info["path"] == str(path) and recorder.process.poll() is None
    summary = run_scrape(params, telemetry=recorder.sink)
    recorder.close()
    assert recorder.info["frames_written"] == summary["control_steps"]
    assert temporal_rows(path)[paths.FORCE] == summary["control_steps"]


def test_a_sigterm_for_the_run_leaves_its_recorder_writing_to_the_end(tmp_path):
    """The supervisor escalates an abort with SIGTERM to the job's whole process group (a Ctrl-C
    reaches the terminal's): the run stops in order, so its recorder must not die of it."""
    params = tiny_params()
    path = tmp_path / "recording.rrd"
    recorder = SubprocessConsumer(RECORDER, path, scene=tiny_scene())
    assert recorder.info["path"] == str(path)  # the child is up, its handlers set
    os.kill(recorder.process.pid, signal.SIGTERM)
    os.kill(recorder.process.pid, signal.SIGINT)
    summary = run_scrape(params, telemetry=recorder.sink)
    recorder.close()
    assert recorder.process.returncode == 0
    assert recorder.info["frames_written"] == summary["control_steps"]
    assert temporal_rows(path)[paths.FORCE] == summary["control_steps"]


def test_a_stalled_telemetry_process_costs_the_run_frames_not_time(tmp_path):
    """A child that stops reading (here: stopped by SIGSTOP, like a hung viewer) fills its pipe; the
    run goes on, frames beyond the bounded backlog are dropped and counted, the rest is kept."""
    params = tiny_params()
    path = tmp_path / "recording.rrd"
    recorder = SubprocessConsumer(RECORDER, path, scene=tiny_scene(), pipe_bytes=4096, max_backlog_bytes=4096)
    os.kill(recorder.process.pid, signal.SIGSTOP)
    try:
        summary = run_scrape(params, telemetry=recorder.sink)
    finally:
        os.kill(recorder.process.pid, signal.SIGCONT)
    assert summary["state"] == "succeeded" and summary["passes_done"] == 2
    recorder.close()
    assert recorder.dropped["telemetry"] > 0 and set(recorder.dropped) == {"telemetry"}
    assert recorder.info["frames_written"] + recorder.dropped["telemetry"] == summary["control_steps"]
    logged = temporal_rows(path)
    assert logged[paths.FORCE] == recorder.info["frames_written"]
    assert logged[paths.STATE_LOG] >= 2  # the state changes were kept: running ... succeeded


KILLED_PARENT = textwrap.dedent(
    """
    import sys
    from workflows.messages import TelemetryMessage
    from workflows.protocols import fan_out
    from workflows.scraping.params import ScrapeParams
    from workflows.scraping.runner import run_scrape
    from workflows.telemetry.scene import ScrapeScene
    from workflows.telemetry.subprocess_host import RECORDER, SubprocessConsumer

    if __name__ == "__main__":
        params = ScrapeParams(policy="scripted", regions=24, passes=5)
        recorder = SubprocessConsumer(RECORDER, sys.argv[1], scene=ScrapeScene.for_run(params))
        print("child", recorder.process.pid, flush=True)

        def progress(msg):
            if isinstance(msg, TelemetryMessage) and msg.step == 300:
                print("moving", flush=True)

        run_scrape(params, telemetry=fan_out([recorder.sink, progress]))
    """
)


def test_when_the_run_s_process_is_killed_the_child_completes_the_recording(tmp_path):
    path = tmp_path / "recording.rrd"
    script = tmp_path / "job.py"
    script.write_text(KILLED_PARENT)
    job = subprocess.Popen([sys.executable, str(script), str(path)], stdout=subprocess.PIPE, text=True)
    assert job.stdout is not None
    child = int(job.stdout.readline().split()[1])
    assert job.stdout.readline().strip() == "moving"
    job.send_signal(signal.SIGKILL)
    job.wait(timeout=30)
    # The child reads the end of its pipe, writes what it has and the file's footer, and exits.
    waited = subprocess.run(["sh", "-c", f"while kill -0 {child} 2>/dev/null; do sleep 0.1; done"], timeout=60)
    assert waited.returncode == 0
    assert temporal_rows(path)[paths.FORCE] >= 100
    verified = subprocess.run(
        [RERUN_BINARY, "rrd", "verify", path], env=rerun_env(tmp_path), capture_output=True, text=True, timeout=120
    )
    assert verified.returncode == 0, verified.stderr


def test_a_sigterm_while_the_recorder_still_starts_does_not_kill_it(tmp_path):
    """An abort during a worker's start: the escalation's SIGTERM to the job's process group can
    reach the recorder before its interpreter has set anything. Held stopped from its birth (as a
    loaded machine may hold it), it is sent SIGTERM and SIGINT, then let go: it records the run."""
    params = tiny_params()
    path = tmp_path / "recording.rrd"
    recorder = SubprocessConsumer(RECORDER, path, scene=tiny_scene(), wait=False)
    os.kill(recorder.process.pid, signal.SIGSTOP)
    os.kill(recorder.process.pid, signal.SIGTERM)
    os.kill(recorder.process.pid, signal.SIGINT)
    os.kill(recorder.process.pid, signal.SIGCONT)
    summary = run_scrape(params, telemetry=recorder.sink)
    recorder.close()
    assert recorder.process.returncode == 0, recorder.process.returncode
    assert recorder.error is None
    assert temporal_rows(path)[paths.FORCE] == summary["control_steps"]
