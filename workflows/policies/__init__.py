"""The shipped policies, by name: what ``policy: <name>`` means for a scraping run or an evaluation.

``default`` is an alias of :data:`DEFAULT_POLICY_NAME`; the others stay available by name so that a
run can be compared with an older skill. How each file was made is in this folder's README.
Importing this module loads nothing heavy (no torch): the web process lists and validates names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ShippedPolicy:
    name: str
    file: str
    description: str

    @property
    def path(self) -> Path:
        return HERE / self.file


SHIPPED_POLICIES: dict[str, ShippedPolicy] = {
    policy.name: policy
    for policy in (
        ShippedPolicy(
            "paper_v0",
            "tqc_panda_scrape_v0.zip",
            "TQC + HER on the paper's reward (Experiment I): reaches the bottom in contact, presses hard; "
            "needs the controller's press cap",
        ),
        ShippedPolicy(
            "force_v1",
            "tqc_force_band_flexible_v1.zip",
            "TQC + HER on the force-band reward with a flexible blade (issue 14): keeps |F| under 20 N "
            "by itself, no press cap needed; simulate it with scraper.blade_stiffness 700",
        ),
    )
}
DEFAULT_POLICY_NAME = "paper_v0"
DEFAULT_POLICY = SHIPPED_POLICIES[DEFAULT_POLICY_NAME].path


def policy_choices() -> list[str]:
    """The names a run may give: ``default`` first, then every shipped policy."""
    return ["default", *SHIPPED_POLICIES]


def shipped_policy(name: str) -> ShippedPolicy | None:
    """The shipped policy ``name`` names (``default``: the default one), or None."""
    return SHIPPED_POLICIES[DEFAULT_POLICY_NAME] if name == "default" else SHIPPED_POLICIES.get(name)


def resolve_policy_path(policy: str) -> Path:
    """A shipped policy's file by name, or ``policy`` as the path of a policy.zip / model zip."""
    shipped = shipped_policy(policy)
    return shipped.path if shipped is not None else Path(policy)
