"""The web process loads no simulation or learning stack: those are the worker's, in its own process."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("torch", "stable_baselines3", "sb3_contrib", "pybullet", "gymnasium", "panda_gym")

# Imports one module in a fresh interpreter, recording for each module the module that imported it
# (the first frame outside importlib when a finder is first asked for it).
PROBE = """
import json, sys

importer = {}


class WhoImports:
    @staticmethod
    def find_spec(name, path=None, target=None):
        if name not in importer:
            frame = sys._getframe(1)
            while frame is not None and frame.f_globals.get("__name__", "").partition(".")[0] == "importlib":
                frame = frame.f_back
            importer[name] = frame.f_globals.get("__name__", "?") if frame is not None else "?"
        return None


sys.meta_path.insert(0, WhoImports)
import MODULE
print(json.dumps({"importer": importer, "loaded": sorted(sys.modules)}))
"""


def heavy_imports(module: str) -> dict[str, str]:
    """Each heavy package ``import module`` loads, with the chain of imports that brought it in."""
    done = subprocess.run(
        [sys.executable, "-c", PROBE.replace("MODULE", module)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout.strip().splitlines()[-1])
    importer: dict[str, str] = report["importer"]
    loaded = {name.partition(".")[0] for name in report["loaded"]}
    chains = {}
    for package in sorted(loaded.intersection(HEAVY)):
        first = next(name for name in importer if name.partition(".")[0] == package)  # in import order
        chain = [first]
        while chain[-1] in importer and importer[chain[-1]] not in chain:
            chain.append(importer[chain[-1]])
        chains[package] = " <- ".join(chain)
    return chains


@pytest.mark.parametrize("module", ["server.app", "scrapelab.cli"])  # scrapelab serve: the CLI, then the app
def test_importing_the_service_loads_no_simulation_or_learning_package(module):
    chains = heavy_imports(module)
    assert not chains, f"{module} must not load these (make the import lazy, or move the light part):\n" + "\n".join(
        f"{package}: {chain}" for package, chain in chains.items()
    )


def test_the_check_names_who_imported_a_heavy_package():
    chains = heavy_imports("workflows.envs.registration")
    assert chains.keys() == {"gymnasium"}
    assert chains["gymnasium"].endswith("<- workflows.envs.registration <- __main__")


# The processes beside a run that draw or drive it, not simulate it: each starts without the physics
# engine (~0.3 s of panda-gym and scipy a process, paid by every job's recorder, viewer and replay).
TELEMETRY_AND_DRIVER = [
    "workflows.telemetry.rerun_recording",
    "workflows.telemetry.viser_view",
    "workflows.telemetry.trajectory",
    "workflows.telemetry.subprocess_host",
    "server.replay",
    "server.recording_rebuild",
    "workflows.robots.franka.robot",
]


@pytest.mark.parametrize("module", TELEMETRY_AND_DRIVER)
def test_the_recorder_viewers_and_the_arms_driver_load_no_physics_engine(module):
    chains = heavy_imports(module)
    assert not chains, f"{module} must not load these (the world's numbers are in workflows.envs.world):\n" + (
        "\n".join(f"{package}: {chain}" for package, chain in chains.items())
    )
