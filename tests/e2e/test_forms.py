"""The submit forms as a chemist fills them in (issue 16): a name, sample and notes on every job,
lengths in millimetres and help in plain words (defect 17), problems across fields at the field they
concern (defect 13), regions counted from 1 as on the run's page (defect 3), and every seed of a
finished experiment offered as a policy (defect 2)."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import expect

from tests.e2e.conftest import Service, screenshot, sign_in_as

RUN_TIMEOUT = 90_000  # ms


def submitted_job(page: Any, service: Service) -> dict[str, Any]:
    """The job the form just submitted (the page moved to it)."""
    page.wait_for_url(re.compile(r"#/jobs/[0-9a-f]+$"))
    return service.api.job(page.url.rsplit("/", 1)[-1])


def test_every_form_takes_a_name_a_sample_and_notes(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    for kind in ("scrape", "train", "evaluate"):
        page.goto(f"/#/new/{kind}")
        for label in ("Name", "Sample / vial id", "Notes"):
            expect(page.get_by_label(label, exact=True)).to_be_visible()
    page.goto("/#/new/scrape")
    page.get_by_label("Name", exact=True).fill("vial 12, second try")
    page.get_by_label("Sample / vial id", exact=True).fill("CX-0042")
    page.get_by_label("Notes", exact=True).fill("crystals at the bottom\nthin film higher up")
    page.get_by_label("Policy").select_option("scripted")
    page.get_by_label("Regions around the wall").fill("2")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_test_id("submit").click()
    job = submitted_job(page, service)
    assert (job["name"], job["sample"]) == ("vial 12, second try", "CX-0042")
    assert job["notes"] == "crystals at the bottom\nthin film higher up"


def test_lengths_are_typed_in_millimetres_with_help_in_plain_words(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    page.get_by_text("Vial size (millimetres)").click()
    radius = page.get_by_label("Inner radius (mm)")
    expect(radius).to_have_value("12.5")  # the 20 mL vial's 0.0125 m
    expect(page.locator('[data-field="vial.inner_radius"] .hint')).to_contain_text("≥ 6, ≤ 50 mm")
    page.get_by_text("Scraper size (millimetres)").click()
    expect(page.get_by_label("Blade thickness (mm)")).to_have_value("1")
    text = page.locator("form.job-form").inner_text()
    for code in ("2*pi", "pi/regions", "hyperparams.yml", ", m."):
        assert code not in text, f"the form's help reads like code: {code!r}"
    radius.fill("10")
    page.get_by_label("Policy").select_option("scripted")
    page.get_by_label("Regions around the wall").fill("2")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_test_id("submit").click()
    job = submitted_job(page, service)
    assert job["params"]["vial"]["inner_radius"] == 0.01, "10 mm reaches the API as 0.01 m"


def test_problems_across_fields_show_at_the_field_in_plain_words(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    form_error = page.get_by_test_id("form-error")
    page.get_by_label("Regions around the wall").fill("2")
    page.get_by_label("Passes per region").fill("1")

    # A fault outside the run: at the region it names, counted as the form counts.
    page.get_by_role("button", name="Add a stuck scraper").click()
    page.get_by_label("Region", exact=True).fill("3")
    page.get_by_test_id("submit").click()
    region_error = page.locator('[data-field="faults.0.region"] .field-error')
    expect(region_error).to_have_text("There is no region 3: this run has 2 regions (1 to 2).")
    expect(page.get_by_label("Region", exact=True)).to_be_focused()
    expect(form_error).to_be_empty()

    # An empty fault field is refused at the field, never sent as region 0, pass 0.
    page.get_by_label("Region", exact=True).fill("")
    page.get_by_label("Pass", exact=True).fill("")
    page.get_by_test_id("submit").click()
    expect(region_error).to_contain_text("Give the region")
    expect(page.locator('[data-field="faults.0.pass"] .field-error')).to_contain_text("Give the pass")
    page.get_by_label("Region", exact=True).fill("1")
    page.get_by_label("Pass", exact=True).fill("1")

    # z_min above z_max: at the highest height, opened from its folded section, in millimetres.
    page.get_by_label("Only these regions").fill("2 2")
    page.get_by_test_id("submit").click()
    expect(page.locator('[data-field="only_regions"] .field-error')).to_contain_text("Region 2 is listed twice")
    page.get_by_label("Only these regions").fill("")
    page.get_by_text("More powder settings").click()
    page.get_by_label("Lowest powder height (mm)").fill("40")
    page.get_by_label("Highest powder height (mm)").fill("10")
    page.get_by_text("More powder settings").click()  # folded again: the error must open it
    page.get_by_test_id("submit").click()
    z_max = page.locator('[data-field="powder.z_max"] .field-error')
    expect(z_max).to_have_text("The highest powder height (10 mm) must be above the lowest (40 mm).")
    expect(page.get_by_label("Highest powder height (mm)")).to_be_focused()
    expect(form_error).to_be_empty()
    assert "only_regions" not in page.locator("form.job-form").inner_text()
    assert "#/new/scrape" in page.url, "nothing was submitted"
    screenshot(page, "submit-cross-field-errors")

    # Seeds given twice, on the training form: at the seeds.
    page.goto("/#/new/train")
    page.get_by_label("Seeds").fill("0 1 1")
    page.get_by_test_id("submit").click()
    expect(page.locator('[data-field="seeds"] .field-error')).to_have_text(
        "Seed 1 is given twice: list each seed once."
    )
    expect(page.get_by_test_id("form-error")).to_be_empty()
    assert "#/new/train" in page.url


def test_regions_count_from_1_in_the_form_as_on_the_page(page: Any, service: Service) -> None:
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    expect(page.locator('[data-field="only_regions"] .hint')).to_contain_text("counted from 1")
    page.get_by_label("Policy").select_option("scripted")
    page.get_by_label("Regions around the wall").fill("3")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_label("Only these regions").fill("2")
    page.get_by_role("button", name="Add a stuck scraper").click()
    page.get_by_label("Region", exact=True).fill("2")
    page.get_by_label("Pass", exact=True).fill("1")
    page.get_by_test_id("submit").click()
    job = submitted_job(page, service)
    try:
        assert job["params"]["only_regions"] == [1], "region 2 of the form is the API's region 1"
        assert (job["params"]["faults"][0]["region"], job["params"]["faults"][0]["pass"]) == (1, 0)
        # The run's page says the same region the form was given.
        expect(page.get_by_test_id("stuck-banner")).to_be_visible(timeout=RUN_TIMEOUT)
        expect(page.get_by_test_id("region")).to_have_text("2 of 3")
    finally:
        service.api.post(job["id"], "abort")


def test_every_seed_of_a_finished_experiment_is_offered(page: Any, service: Service) -> None:
    experiment = service.api.wait(service.experiment_id, "succeeded", timeout=150)
    sign_in_as(page, "operator")
    for kind in ("evaluate", "scrape"):
        page.goto(f"/#/new/{kind}")
        options = page.get_by_label("Policy").locator("option")
        # The form asks the service for the policies once it is drawn: wait for the answer.
        expect(page.get_by_label("Policy").locator(f'option[value="job:{experiment["id"]}/seed:0"]')).to_be_attached()
        values = [option.get_attribute("value") for option in options.all()]
        for seed in experiment["params"]["seeds"]:
            assert f"job:{experiment['id']}/seed:{seed}" in values, (kind, values)
    # The training page offers each seed and the best, with "Evaluate" and "Scrape with this policy".
    page.goto(f"/#/jobs/{experiment['id']}")
    offered = page.get_by_test_id("trained-policies")
    best = offered.locator(f'tr[data-policy="job:{experiment["id"]}/best"]')
    expect(best).to_be_visible()
    expect(offered.locator("tr[data-policy]")).to_have_count(len(experiment["params"]["seeds"]) + 1)
    best.get_by_role("link", name="Scrape with this policy").click()
    expect(page).to_have_url(re.compile(r"#/new/scrape\?policy="))
    expect(page.get_by_label("Policy")).to_have_value(f"job:{experiment['id']}/best")
    page.go_back()
    seed_1 = page.get_by_test_id("trained-policies").locator(f'tr[data-policy="job:{experiment["id"]}/seed:1"]')
    seed_1.get_by_role("link", name="Evaluate").click()
    expect(page.get_by_label("Policy")).to_have_value(f"job:{experiment['id']}/seed:1")
    page.get_by_label("Episodes").fill("1")
    page.get_by_test_id("submit").click()
    job = submitted_job(page, service)
    assert job["params"]["policy"] == f"job:{experiment['id']}/seed:1"


def test_a_policy_chosen_in_the_form_brings_the_scene_it_learnt_in(page: Any, service: Service) -> None:
    """force_v1 learnt on a flexible blade: choosing it fills its blade in (the form sends every field,
    so an empty one would have run it rigid) and says so; another policy gives the field back."""
    sign_in_as(page, "operator")
    page.goto("/#/new/scrape")
    stiffness = page.locator('[data-field="scraper.blade_stiffness"] input')
    note = page.get_by_test_id("policy-world")
    expect(stiffness).to_have_value("")  # the default policy learnt on the rigid blade
    page.get_by_label("Policy").select_option("force_v1")
    expect(stiffness).to_have_value("700")
    expect(note).to_contain_text("This policy learnt with scraper.blade_stiffness 700")
    page.get_by_label("Policy").select_option("paper_v0")
    expect(stiffness).to_have_value("")
    expect(note).to_have_text("")
    page.get_by_label("Policy").select_option("force_v1")
    page.get_by_label("Regions around the wall").fill("1")
    page.get_by_label("Passes per region").fill("1")
    page.get_by_test_id("submit").click()
    job = submitted_job(page, service)
    assert job["params"]["policy"] == "force_v1" and job["params"]["scraper"]["blade_stiffness"] == 700.0
    page.goto("/#/new/evaluate?policy=force_v1")
    expect(page.get_by_test_id("policy-world")).to_contain_text("it is evaluated so")
