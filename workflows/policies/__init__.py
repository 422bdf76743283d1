"""The shipped policies, by name: what ``policy: <name>`` means for a scraping run or an evaluation.

``default`` is an alias of :data:`DEFAULT_POLICY_NAME`; the others stay available by name so that a
run can be compared with an older skill. How each file was made is in this folder's README.
Importing this module loads nothing heavy (no torch): the web process lists and validates names.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
            "TQC + HER on the force-band reward with a flexible blade (issue 14), run on its blade "
            "(scraper.blade_stiffness 700, from its manifest): no pass cut with the press cap on; with the "
            "cap off, half of a 24 x 5 run's passes go over 20 N",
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


def policy_world(policy: str | Path) -> dict[str, Any]:
    """The world a policy learnt in: its manifest's ``env_kwargs`` (vial, scraper, powder, reward, ...),
    or for a run directory's checkpoint its ``config.yaml``'s. Read without torch; ``{}`` for
    ``scripted`` and for a file that says none (loading the policy then says what is wrong with it)."""
    if str(policy) == "scripted":
        return {}
    path = resolve_policy_path(str(policy))
    try:
        with zipfile.ZipFile(path) as archive:
            if "manifest.json" in archive.namelist():
                world = json.loads(archive.read("manifest.json")).get("env_kwargs")
                return dict(world) if isinstance(world, Mapping) else {}
    except (OSError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    config = path.parent / "config.yaml"
    if config.is_file():
        import yaml

        try:
            world = (yaml.safe_load(config.read_text()) or {}).get("env_kwargs")
        except (OSError, yaml.YAMLError, AttributeError):
            return {}
        return dict(world) if isinstance(world, Mapping) else {}
    return {}


def deep_merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` on top, mapping by mapping: a key ``over`` gives wins, one it leaves out
    keeps ``base``'s (``{"scraper": {"length": 0.17}}`` over a policy's ``{"scraper": {"blade_stiffness":
    700}}`` keeps the blade)."""
    merged = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = deep_merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def differences_from(learnt: Mapping[str, Any], now: Mapping[str, Any], where: str = "") -> list[str]:
    """Each value of ``learnt`` (a policy's world) that ``now`` has otherwise, as
    ``"scraper.blade_stiffness 300 (the policy learnt with 700)"``."""
    found: list[str] = []
    for name, value in learnt.items():
        here = now.get(name) if isinstance(now, Mapping) else None
        path = f"{where}.{name}" if where else str(name)
        if isinstance(value, Mapping):
            found += differences_from(value, here if isinstance(here, Mapping) else {}, path)
        elif here != value:
            found.append(f"{path} {_shown(here)} (the policy learnt with {_shown(value)})")
    return found


def _shown(value: Any) -> str:
    return "none" if value is None else f"{value:g}" if isinstance(value, float) else str(value)
