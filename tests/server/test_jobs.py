"""The job API with real workers: submit, follow, finish, inspect; the state machine's refusals."""

from __future__ import annotations

import json

from tests.server.conftest import SMALL_SCRAPE, Api, auth


def test_a_scraping_run_goes_from_queued_to_succeeded_and_keeps_its_record(service: Api) -> None:
    submitted = service.submit("scrape", SMALL_SCRAPE)
    assert submitted["state"] == "queued"
    assert submitted["submitted_by"] == "olive"
    assert submitted["params"]["regions"] == 2 and submitted["params"]["force_limit_n"] == 20.0  # defaults filled in

    # succeeded as soon as the run reported it; its worker's exit code once that has closed its viewers
    job = service.wait(submitted["id"], "succeeded", until=lambda j: j["exit_code"] is not None)
    # Two regions of 24, one pass each: done, but short of the default 95 % powder target, and it says so.
    assert job["exit_reason"].startswith("all selected regions scraped, but only ")
    assert job["result"]["target_met"] is False and job["result"]["powder_target"] == 0.95
    assert job["exit_code"] == 0
    assert job["result"]["passes_done"] == 2 and job["result"]["powder_recovered"] > 0.05
    assert job["started_at"] and job["finished_at"] and job["duration_s"] > 0
    assert job["progress"]["regions"] == 2

    events = service.events(job["id"])
    transitions = [(e["data"]["from"], e["data"]["to"]) for e in events if e["kind"] == "state"]
    assert transitions == [("queued", "running"), ("running", "succeeded")]  # exactly one terminal record
    assert {"tool_taken", "tool_returned"} <= {e["kind"] for e in events}

    metrics = service.client.get(f"/api/jobs/{job['id']}/metrics").json()
    assert [(p["region"], p["pass"]) for p in metrics["passes"]] == [(0, 0), (1, 0)]

    files = {f["path"]: f for f in service.client.get(f"/api/jobs/{job['id']}/files").json()}
    assert {"summary.json", "messages.jsonl", "worker.log"} <= set(files)
    assert "job.json" not in files and "commands.jsonl" not in files
    summary = service.client.get(files["summary.json"]["url"])
    assert summary.status_code == 200
    assert json.loads(summary.content)["state"] == "succeeded"


def test_jobs_are_listed_newest_first_and_filtered_by_kind_and_state(service: Api) -> None:
    first = service.submit("scrape", SMALL_SCRAPE)
    second = service.submit("evaluate", {"episodes": 1})
    service.wait(first["id"], "succeeded")
    service.wait(second["id"], "succeeded")
    listing = service.client.get("/api/jobs").json()
    assert [j["id"] for j in listing["items"]] == [second["id"], first["id"]] and listing["count"] == 2
    scrapes = service.client.get("/api/jobs", params={"kind": "scrape"}).json()
    assert [j["id"] for j in scrapes["items"]] == [first["id"]]
    assert service.client.get("/api/jobs", params={"state": "failed"}).json()["count"] == 0
    bad = service.client.get("/api/jobs", params={"state": "finished"})
    assert bad.status_code == 422 and "succeeded" in bad.text  # says which states exist


def test_an_evaluation_job_reports_success_per_episode(service: Api) -> None:
    job = service.wait(service.submit("evaluate", {"policy": "default", "episodes": 3})["id"], "succeeded")
    assert job["result"]["episodes"] == 3 and 0.0 <= job["result"]["success_rate"] <= 1.0
    metrics = service.client.get(f"/api/jobs/{job['id']}/metrics").json()
    assert [e["seed"] for e in metrics["episodes"]] == [10_000, 10_001, 10_002]


def test_illegal_requests_are_409_and_change_nothing(service: Api) -> None:
    job = service.wait(service.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
    for action in ("abort", "reset"):
        response = service.post(job["id"], action)
        assert response.status_code == 409, response.text
        assert "succeeded" in response.json()["detail"]
    assert service.job(job["id"])["state"] == "succeeded"
    assert [e for e in service.events(job["id"]) if e["kind"] == "state"][-1]["data"]["to"] == "succeeded"


def test_unknown_jobs_are_404(service: Api) -> None:
    for path in ("", "/events", "/metrics", "/files", "/files/summary.json", "/stream"):
        response = service.client.get(f"/api/jobs/nosuchjob{path}")
        assert response.status_code == 404, path
        assert "nosuchjob" in response.json()["detail"]
    assert service.post("nosuchjob", "abort").status_code == 404


def test_file_downloads_cannot_leave_the_job_directory(service: Api, settings) -> None:  # type: ignore[no-untyped-def]
    job = service.wait(service.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
    secret = settings.data_dir / "secret.txt"
    secret.write_text("not for download")
    run_dir = settings.jobs_dir / job["id"]
    (run_dir / "link_out").symlink_to(secret)
    base = f"/api/jobs/{job['id']}/files"
    for path in (
        "../../secret.txt",
        "..%2F..%2Fsecret.txt",
        "%2e%2e/%2e%2e/secret.txt",
        f"{settings.data_dir.resolve()}/secret.txt",
        "/etc/passwd",
        "link_out",
        "job.json",
        "nothing-here.txt",
        "",
    ):
        response = service.client.get(f"{base}/{path}")
        assert response.status_code == 404, (path, response.status_code)
        assert b"not for download" not in response.content
    assert "scrapelab.db" not in service.client.get(base).text


def test_a_stream_follows_a_job_to_its_end(service: Api) -> None:
    job = service.submit("scrape", SMALL_SCRAPE)
    kinds = []
    states = []
    with service.client.stream("GET", f"/api/jobs/{job['id']}/stream") as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        for line in response.iter_lines():
            if line.startswith("event:"):
                kinds.append(line.split(":", 1)[1].strip())
            if line.startswith("data:") and '"type": "job"' in line.replace('":"', '": "'):
                states.append(json.loads(line[5:])["job"]["state"])
    assert kinds[0] == "job" and states[-1] == "succeeded"
    assert {"state", "progress", "event", "telemetry", "metrics"} <= set(kinds)


def test_the_concurrency_limit_queues_jobs(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.server.conftest import STUCK_SCRAPE, make_settings, running_service

    with running_service(make_settings(tmp_path / "data", max_concurrent_jobs=1)) as api:
        first = api.submit("scrape", STUCK_SCRAPE)  # waits for an operator: holds its slot
        api.wait(first["id"], "needs_attention")
        second = api.submit("scrape", SMALL_SCRAPE)
        assert api.job(second["id"])["state"] == "queued"
        assert api.client.get("/api/health").json()["running_jobs"] == 1
        assert api.post(second["id"], "reset").status_code == 409  # not waiting for an operator
        assert api.post(first["id"], "reset").status_code == 200
        api.wait(first["id"], "succeeded")
        api.wait(second["id"], "succeeded")


def test_a_queued_job_can_be_aborted_before_it_starts(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from tests.server.conftest import STUCK_SCRAPE, make_settings, running_service

    with running_service(make_settings(tmp_path / "data", max_concurrent_jobs=1)) as api:
        first = api.submit("scrape", STUCK_SCRAPE)
        api.wait(first["id"], "needs_attention")
        second = api.submit("scrape", SMALL_SCRAPE)
        aborted = api.post(second["id"], "abort", role="admin").json()
        assert aborted["state"] == "aborted" and "before it started" in aborted["exit_reason"]
        assert api.post(first["id"], "abort").status_code == 200
        api.wait(first["id"], "aborted")


def test_who_acted_is_recorded(service: Api) -> None:
    job = service.submit("scrape", SMALL_SCRAPE, role="admin")
    assert job["submitted_by"] == "ada"
    first = service.events(job["id"])[0]
    assert first["kind"] == "submitted" and first["by"] == "ada"
    service.wait(job["id"], "succeeded")
    assert service.client.get("/api/me", headers=auth("viewer")).json() == {
        "who": "vera",
        "role": "viewer",
        "can_write": False,
    }


def test_half_written_files_are_not_listed(service: Api) -> None:
    job = service.wait(service.submit("scrape", SMALL_SCRAPE)["id"], "succeeded")
    run_dir = service.settings.jobs_dir.resolve() / job["id"]
    (run_dir / ".worker.abc123.tmp").write_text("12345:67890")  # an atomic write caught midway
    listed = {f["path"] for f in service.client.get(f"/api/jobs/{job['id']}/files").json()}
    assert "summary.json" in listed and not any(name.startswith(".") for name in listed), listed
