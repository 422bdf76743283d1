"""GET /api/jobs/{id}/report.html: a finished run's report as one self-contained file."""

from __future__ import annotations

import re

from tests.server.conftest import SMALL_SCRAPE, Api, auth


def test_a_finished_run_gets_a_report_that_needs_nothing_else(service: Api) -> None:
    response = service.client.post(
        "/api/jobs",
        json={"kind": "scrape", "params": SMALL_SCRAPE, "name": "<script>alert(1)</script>", "notes": "a & b"},
        headers=auth("operator"),
    )
    job = service.wait(response.json()["id"], "succeeded", "failed")
    report = service.client.get(f"/api/jobs/{job['id']}/report.html")
    assert report.status_code == 200
    assert report.headers["content-disposition"] == f'attachment; filename="scrapelab-report-{job["id"]}.html"'
    assert "script-src" not in report.headers["content-security-policy"]  # no script may run in it
    assert "sandbox" in report.headers["content-security-policy"]
    text = report.text
    assert "<script" not in text and "&lt;script&gt;alert(1)&lt;/script&gt;" in text and "a &amp; b" in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", text)
    for section in ("Outcome", "Parameters", "Event log"):
        assert f">{section}</h2>" in text


def test_a_report_waits_for_the_end_of_the_run(service: Api) -> None:
    job = service.submit("scrape", {**SMALL_SCRAPE, "faults": [{"region": 0, "pass": 0}]})
    try:
        response = service.client.get(f"/api/jobs/{job['id']}/report.html")
        assert response.status_code == 409
        assert "once it has ended" in response.json()["detail"]
    finally:
        service.post(job["id"], "abort")
    assert service.client.get("/api/jobs/nosuchjob/report.html").status_code == 404
