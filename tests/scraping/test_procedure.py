"""Every path of a scraping run, asserted on its states, events and results."""

import json
import threading

import pytest
from pydantic import BaseModel, ValidationError

from workflows.messages import SEVERITY, EventKind, Message, ProgressMessage, Severity, parse_message, to_wire
from workflows.protocols import CommandQueue
from workflows.scraping.params import ScrapeParams
from workflows.scraping.runner import run_scrape


class Recorder:
    """Collects the run's messages, as they would cross the wire (each one checked to read back as
    it was sent); can answer needs_attention with a command, as an operator would."""

    def __init__(self, commands: CommandQueue | None = None, answer: str | None = None) -> None:
        self.messages: list[dict] = []
        self.commands = commands
        self.answer = answer

    def __call__(self, msg: Message) -> None:
        assert isinstance(msg, BaseModel), f"a sink gets typed messages, not {type(msg).__name__}"
        wire = to_wire(msg)
        assert parse_message(wire) == msg
        self.messages.append(wire)
        if wire["type"] == "state" and wire["state"] == "needs_attention" and self.commands and self.answer:
            threading.Timer(0.3, self.commands.put, args=(self.answer,), kwargs={"by": "alice"}).start()

    def states(self) -> list[str]:
        return [m["state"] for m in self.messages if m["type"] == "state"]

    def of(self, kind: str) -> list[dict]:
        return [m for m in self.messages if m["type"] == kind]


def kinds(summary: dict) -> list[str]:
    return [event["kind"] for event in summary["events"]]


def test_a_normal_run_completes_and_recovers_powder(tmp_path):
    recorder = Recorder()
    summary = run_scrape(ScrapeParams(regions=3, passes=2), run_dir=tmp_path, sink=recorder)
    assert summary["state"] == "succeeded"
    assert summary["passes_done"] == 6 and summary["passes_reached_goal"] == 6
    assert summary["powder_recovered"] > 0.05
    assert kinds(summary).count("tool_taken") == 3 and kinds(summary).count("tool_returned") == 3
    assert kinds(summary).count("vial_rotated") == 2
    for result in summary["per_pass"]:
        assert result["contact_ratio"] > 0.2 and result["peak_force_n"] < 200 and result["cut_by"] is None
    assert [r["region"] for r in summary["per_region"]] == [0, 1, 2]
    assert json.loads((tmp_path / "summary.json").read_text())["state"] == "succeeded"
    states = recorder.states()
    assert states[0] == "starting" and states[-1] == "succeeded"
    assert {"taking_tool", "scraping", "retreating", "returning_tool", "rotating"} <= set(states)
    progress = recorder.of("progress")
    assert [(p["region"], p["pass"]) for p in progress] == [(r, p) for r in range(3) for p in range(2)]
    telemetry = recorder.of("telemetry")
    assert len(telemetry) == summary["control_steps"]
    frame = telemetry[0]
    assert len(frame["joints"]) == 7 and len(frame["tcp"]) == 3 and len(frame["force"]) == 3
    assert len(frame["tcp_orientation"]) == 4 and isinstance(frame["contact"], bool)
    assert len(recorder.of("powder")) == 6
    # The run tells what happens; its result is the job's edge to report (workflows/jobs.py), once.
    assert recorder.of("result") == []
    # The summary lists every event the run sent, in the same order and shape.
    sent = recorder.of("event")
    assert [(e["kind"], e["region"], e["pass"], e["message"]) for e in summary["events"]] == [
        (m["kind"], m["region"], m["pass"], m["message"]) for m in sent
    ]
    rotated = next(e for e in summary["events"] if e["kind"] == "vial_rotated")
    assert set(rotated) == {"kind", "message", "region", "pass", "sim_time", "wall_time", "angle_rad"}


def test_force_over_the_limit_cuts_the_pass_and_retreats_at_once():
    recorder = Recorder()
    summary = run_scrape(ScrapeParams(policy="scripted", regions=1, passes=2, force_limit_n=0.5), sink=recorder)
    cuts = [e for e in summary["events"] if e["kind"] == "force_limit"]
    assert cuts and all(e["force_n"] > 0.5 for e in cuts)  # the extras flat, as the REST result has them
    sent = [m for m in recorder.of("event") if m["kind"] == EventKind.force_limit]
    assert [m["data"]["force_n"] for m in sent] == [e["force_n"] for e in cuts]
    assert all(r["cut_by"] == "force_limit" and not r["reached_goal"] for r in summary["per_pass"])
    # The message right after the force event is the retreat: no further scraping step comes first.
    index = next(i for i, m in enumerate(recorder.messages) if m["type"] == "event" and m["kind"] == "force_limit")
    assert recorder.messages[index + 1]["type"] == "state" and recorder.messages[index + 1]["state"] == "retreating"
    assert summary["state"] == "succeeded"


def test_a_run_whose_passes_are_all_cut_succeeds_but_says_its_powder_target_was_not_met():
    recorder = Recorder()
    params = ScrapeParams(policy="scripted", regions=2, passes=2, force_limit_n=0.5)
    summary = run_scrape(params, sink=recorder)
    assert summary["state"] == "succeeded" and summary["passes_cut"] == 4
    assert summary["powder_target"] == 0.95 and summary["target_met"] is False
    recovered = f"{summary['powder_recovered'] * 100:.1f} %"
    assert summary["reason"] == (
        "all selected regions scraped with warnings: 4 of 4 passes cut by the force limit (|Fz| over 0.5 N: 4); "
        f"only {recovered} of the powder was recovered (target 95 %): "
        "4 of 4 passes were cut by the force limit (|Fz| 0.5 N), so look at the forces on the scraper "
        "against that limit and at the press force cap (press_force_n: 10 N)"
    )
    assert recorder.of("state")[-1]["reason"] == summary["reason"]  # what the job's exit_reason becomes
    missed = [e for e in summary["events"] if e["kind"] == "powder_target_missed"]
    assert len(missed) == 1 and missed[0]["passes_cut"] == 4 and missed[0]["powder_target"] == 0.95
    assert missed[0]["message"] in summary["reason"]
    assert SEVERITY[EventKind.powder_target_missed] is Severity.warning


def test_a_run_with_a_pass_cut_has_not_met_its_target_whatever_its_powder():
    """Powder a pass took off before a force limit cut it was not taken off safely: the run still
    succeeds (every region was scraped), but says so first, and its target is not met."""
    params = ScrapeParams(policy="scripted", regions=2, passes=2, force_limit_n=0.5, total_force_limit_n=0.4)
    summary = run_scrape(params.model_copy(update={"powder_target": 0.0}))
    assert summary["state"] == "succeeded" and summary["powder_recovered"] >= 0.0
    assert summary["passes_cut"] == 4 and sum(summary["passes_cut_by"].values()) == 4
    assert summary["target_met"] is False
    assert summary["reason"].startswith(
        "all selected regions scraped with warnings: 4 of 4 passes cut by the force limit ("
    )
    assert "but not within the force limits" in summary["reason"]
    cut = [e for e in summary["events"] if e["kind"] == "passes_cut"]
    assert len(cut) == 1 and cut[0]["passes_cut"] == 4 and cut[0]["message"] in summary["reason"]
    assert SEVERITY[EventKind.passes_cut] is Severity.warning
    assert "powder_target_missed" not in kinds(summary)  # the powder came off: what fell short is the force
    # The same run within its limits met the target, and says nothing more.
    clean = run_scrape(ScrapeParams(policy="scripted", regions=2, passes=2, powder_target=0.0))
    assert clean["passes_cut"] == 0 and clean["passes_cut_by"] == {}
    assert clean["target_met"] is True and clean["reason"] == "all selected regions scraped"


def test_a_target_that_more_passes_would_reach_names_the_passes_and_the_powder_map():
    summary = run_scrape(ScrapeParams(policy="scripted", regions=2, passes=1, powder_target=1.0))
    assert summary["state"] == "succeeded" and summary["target_met"] is False and summary["passes_cut"] == 0
    assert "(target 100 %): every pass reached the bottom of the vial" in summary["reason"]
    assert "powder map" in summary["reason"] and "more passes per region (now 1)" in summary["reason"]


def test_a_scripted_run_meets_a_modest_target_and_says_nothing_more():
    summary = run_scrape(ScrapeParams(policy="scripted", regions=3, passes=2, powder_target=0.3))
    assert summary["powder_recovered"] >= 0.3
    assert summary["state"] == "succeeded" and summary["target_met"] is True
    assert summary["reason"] == "all selected regions scraped"
    assert "powder_target_missed" not in kinds(summary)


def test_regions_skipped_as_clean_count_as_recovered_against_the_target():
    # One side of the vial holds all the powder: the clean side is skipped and costs the target nothing.
    by_powder = {"policy": "scripted", "regions": 8, "passes": 1, "region_selection": "powder"}
    one_side = ScrapeParams.model_validate({**by_powder, "powder": {"profile": "one_side"}, "powder_target": 0.85})
    summary = run_scrape(one_side)
    assert summary["regions_skipped"] and summary["powder_recovered"] >= 0.85 and summary["target_met"] is True
    # Regions skipped with powder still on them are named among the reasons the target was missed.
    missed = run_scrape(ScrapeParams.model_validate({**by_powder, "powder_threshold": 0.9}))
    assert missed["regions_skipped"] and missed["target_met"] is False
    assert f"the {len(missed['regions_skipped'])} regions skipped as clean still hold" in missed["reason"]


def test_total_force_limit_is_configurable():
    summary = run_scrape(ScrapeParams(policy="scripted", regions=1, passes=1, total_force_limit_n=1.0))
    assert [r["cut_by"] for r in summary["per_pass"]] == ["total_force_limit"]


def test_stuck_then_reset_resumes_the_interrupted_pass_and_completes():
    commands = CommandQueue()
    recorder = Recorder(commands, answer="reset")
    params = ScrapeParams(regions=3, passes=2, faults=[{"region": 1, "pass": 1}])
    summary = run_scrape(params, sink=recorder, commands=commands)
    assert summary["state"] == "succeeded"
    states = recorder.states()
    waiting = states.index("needs_attention")
    assert "scraping" in states[waiting + 1 :] and states[-1] == "succeeded"
    stuck = next(m for m in recorder.of("state") if m["state"] == "needs_attention")
    assert "stuck" in stuck["reason"] and "Free the scraper by hand" in stuck["reason"]
    assert (stuck["region"], stuck["pass"]) == (1, 1)
    assert [k for k in kinds(summary) if k in ("fault_injected", "stuck", "reset")] == [
        "fault_injected",
        "stuck",
        "reset",
    ]
    reset = next(e for e in summary["events"] if e["kind"] == "reset")
    assert reset["by"] == "alice"
    fault = next(e for e in summary["events"] if e["kind"] == "fault_injected")
    assert (fault["region"], fault["pass"]) == (1, 1)
    passes = [(r["region"], r["pass_index"], r["resumed_after_reset"]) for r in summary["per_pass"]]
    assert passes == [(0, 0, False), (0, 1, False), (1, 0, False), (1, 1, True), (2, 0, False), (2, 1, False)]
    assert all(r["reached_goal"] for r in summary["per_pass"])
    # While it waited, the robot held still: no telemetry between needs_attention and the reset.
    i = next(i for i, m in enumerate(recorder.messages) if m.get("state") == "needs_attention")
    j = next(i for i, m in enumerate(recorder.messages) if m.get("kind") == "reset")
    assert not [m for m in recorder.messages[i:j] if m["type"] == "telemetry"]


def test_stuck_then_abort_ends_the_run_safely_with_everything_recorded():
    commands = CommandQueue()
    recorder = Recorder(commands, answer="abort")
    params = ScrapeParams(regions=3, passes=2, faults=[{"region": 1, "pass": 0}])
    summary = run_scrape(params, sink=recorder, commands=commands)
    assert summary["state"] == "aborted" and "alice" in summary["reason"]
    assert recorder.states()[-1] == "aborted"
    assert {"stuck", "abort", "retreat_skipped", "tool_returned"} <= set(kinds(summary))
    # The interrupted pass is recorded too, as not having reached its goal; nothing after it ran.
    assert [(r["region"], r["pass_index"]) for r in summary["per_pass"]] == [(0, 0), (0, 1), (1, 0)]
    assert not summary["per_pass"][-1]["reached_goal"]


def test_abort_during_a_pass_retreats_and_returns_the_tool():
    commands = CommandQueue()
    recorder = Recorder()

    def sink(msg: Message) -> None:
        recorder(msg)
        if isinstance(msg, ProgressMessage) and msg.region == 1:
            commands.put("abort", by="bob")

    summary = run_scrape(ScrapeParams(regions=3, passes=2), sink=sink, commands=commands)
    assert summary["state"] == "aborted" and "bob" in summary["reason"]
    assert "retreat_skipped" not in kinds(summary) and kinds(summary)[-1] == "tool_returned"


def _per_region_total(summary: dict) -> float:
    return sum(r["powder_removed"] for r in summary["per_region"])


@pytest.mark.parametrize("policy", ["scripted", "default"])
def test_the_powder_per_region_adds_up_to_the_powder_recovered(policy):
    """Every sweep counts: the blade's way back up along the wall (the retreat) as well as the pass."""
    summary = run_scrape(ScrapeParams(policy=policy, regions=3, passes=2))
    assert summary["powder_recovered"] > 0.05
    assert _per_region_total(summary) == pytest.approx(summary["powder_recovered"], abs=1e-5)
    assert sum(p["powder_removed"] for p in summary["per_pass"]) == pytest.approx(summary["powder_recovered"], abs=1e-5)


def test_an_aborted_run_counts_the_powder_of_its_unfinished_pass_too():
    commands = CommandQueue()

    def sink(msg: Message) -> None:
        if isinstance(msg, ProgressMessage) and msg.region == 1:
            commands.put("abort", by="bob")

    summary = run_scrape(ScrapeParams(regions=3, passes=2), sink=sink, commands=commands)
    assert summary["state"] == "aborted"
    assert _per_region_total(summary) == pytest.approx(summary["powder_recovered"], abs=1e-5)


def test_a_free_vial_that_topples_fails_the_run_with_its_reason():
    # High friction on the bench and no force cap: the blade pushes the vial over instead of sliding it.
    params = ScrapeParams(
        regions=2, passes=2, vial={"in_rack": False, "friction": 1.5}, press_force_n=None, force_limit_n=200
    )
    summary = run_scrape(params)
    assert summary["state"] == "failed"
    assert "vial toppled" in summary["reason"] and "rack" in summary["reason"]
    assert "vial_toppled" in kinds(summary)


def test_the_force_cap_keeps_the_same_free_vial_standing():
    params = ScrapeParams(regions=2, passes=2, vial={"in_rack": False, "friction": 1.5})
    assert run_scrape(params)["state"] == "succeeded"


def test_powder_only_selection_skips_clean_regions():
    params = ScrapeParams(
        policy="scripted", regions=8, passes=1, powder={"profile": "one_side"}, region_selection="powder"
    )
    summary = run_scrape(params)
    assert summary["state"] == "succeeded"
    assert summary["regions_skipped"] and set(summary["regions_skipped"]).isdisjoint(summary["regions_scraped"])
    assert summary["regions_scraped"] == [0, 1, 2, 6, 7] and summary["passes_done"] == 5
    full = run_scrape(ScrapeParams.model_validate({**params.model_dump(by_alias=True), "region_selection": "all"}))
    assert full["passes_done"] == 8


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"regions": 0}, "regions"),
        ({"passes": 0}, "passes"),
        ({"force_limit_n": -5}, "force_limit_n"),
        ({"regions": 4, "faults": [{"region": 4, "pass": 0}]}, "outside the run"),
        ({"region_selection": "dirty"}, "region_selection"),
        ({"vial": {"inner_radius": 0.002}}, "inner_radius"),
        ({"powder": {"profile": "stripes"}}, "profile"),
        ({"only_regions": [30]}, "does not exist"),
        ({"powder_target": 1.5}, "powder_target"),
        ({"powder_target": -0.2}, "powder_target"),
    ],
)
def test_bad_parameters_are_refused_before_anything_moves(raw, message):
    with pytest.raises(ValidationError) as err:
        ScrapeParams.model_validate(raw)
    assert message in str(err.value)


def test_a_missing_policy_file_is_refused_before_the_run_starts(tmp_path):
    recorder = Recorder()
    with pytest.raises(ValueError, match="no policy file"):
        run_scrape(ScrapeParams(policy=str(tmp_path / "nope.zip")), run_dir=tmp_path, sink=recorder)
    assert recorder.messages == [] and not (tmp_path / "summary.json").exists()


def test_the_force_aware_policy_in_its_world_reaches_every_goal_uncut():
    """``force_v1`` (issue 14) as a user gets it: on the flexible blade its manifest names (applied
    without being asked) and with the controller's press cap on, every pass reaches the goal in
    contact and none is cut. (With the cap off it is not safe by itself: docs/results.md (e).)"""
    summary = run_scrape(ScrapeParams(policy="force_v1", regions=2, passes=2, seed=0))
    assert summary["params"]["scraper"]["blade_stiffness"] == 700.0
    assert summary["state"] == "succeeded"
    assert summary["passes_reached_goal"] == 4 and summary["passes_cut"] == 0
    for result in summary["per_pass"]:
        assert result["peak_fz_n"] < 20.0 and result["contact_ratio"] > 0.2
    assert summary["powder_recovered"] > 0.05
