"""``scrapelab scrape``: what a run uses is what was asked for, by ``--params`` or by a flag."""

import json

from scrapelab.cli import main
from workflows.scraping.params import ScrapeParams

# Every field that a flag also sets, none at its default (a flag's default must not overwrite it).
EVERY_FLAGGED_FIELD = {
    "policy": "scripted",
    "regions": 2,
    "passes": 1,
    "force_limit_n": 30.0,
    "powder_target": 0.5,
    "region_selection": "powder",
    "powder": {"profile": "one_side"},
    "vial": {"in_rack": False},
    "faults": [{"region": 1, "pass": 0}],
    "seed": 3,
}


def params_used(out) -> dict:
    return json.loads((out / "summary.json").read_text())["params"]


def test_params_given_as_json_are_the_ones_the_run_uses(tmp_path):
    code = main(["scrape", "--params", json.dumps(EVERY_FLAGGED_FIELD), "--out", str(tmp_path)])
    assert code in (0, 1)  # ran (the stuck fault may end it): not refused
    expected = ScrapeParams.model_validate(EVERY_FLAGGED_FIELD).model_dump(mode="json", by_alias=True)
    assert params_used(tmp_path) == expected


def test_explicit_flags_override_params_and_unset_ones_do_not(tmp_path):
    given = {
        "regions": 6,
        "passes": 3,
        "force_limit_n": 30.0,
        "seed": 7,
        "powder": {"profile": "patches", "bands": 6},
        "stuck_timeout_s": 0.5,
        "faults": [{"region": 5, "pass": 2}],
    }
    flags = ["--regions", "2", "--passes", "1", "--force-limit", "25", "--powder", "one_side", "--policy", "scripted"]
    flags += ["--powder-target", "0.2"]
    code = main(["scrape", "--params", json.dumps(given), *flags, "--stuck", "0:0", "--out", str(tmp_path)])
    assert code in (0, 1)
    used = params_used(tmp_path)
    assert (used["regions"], used["passes"], used["force_limit_n"], used["policy"]) == (2, 1, 25.0, "scripted")
    assert used["powder_target"] == 0.2
    assert used["powder"]["profile"] == "one_side" and used["powder"]["bands"] == 6  # merged, not replaced
    assert [(f["region"], f["pass"]) for f in used["faults"]] == [(0, 0)]
    assert (used["seed"], used["stuck_timeout_s"]) == (7, 0.5)  # no flag given: --params stands
    defaults = ScrapeParams().model_dump(mode="json", by_alias=True)
    assert (used["region_selection"], used["vial"]) == (defaults["region_selection"], defaults["vial"])
