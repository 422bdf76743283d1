"""The tiers of the suite, and what a test's tier decides about the service it starts.

Each test is marked by what it starts (``tests/conftest.py`` marks them at collection):

- ``browser``: a real headless Chromium (it uses the fixture ``playwright``);
- ``ray``: a real Ray cluster on loopback (``ray_cluster``, or a test run on the ``ray`` executor);
- ``franka``: a franky-sim rig (``rig``, ``own_rig``, ``gripper_rig``);
- ``process``: real worker or service processes, where the process is the point (a kill, a hang, a
  restart of the service, a full disk, the live viewers' processes); marked on the test or module;
- ``training``: trains a model with SB3 (marked on the test or module);
- ``fast``: none of those, given by ``tests/conftest.py``: ``pytest -m fast`` is the fast tier.

A service a test starts runs its jobs in threads of the test's process (the inline executor,
``server/jobs/inline_executor.py``) unless the test is marked ``process`` or ``browser``: then as
worker processes, as a chemist's service runs them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

SLOW = ("browser", "ray", "franka", "process", "training")
BY_FIXTURE = {
    "browser": {"playwright"},
    "ray": {"ray_cluster"},
    "franka": {"rig", "own_rig", "gripper_rig"},
}
PROCESS_EXECUTOR_TIERS = ("process", "browser")

# Set before each test's fixtures by tests/conftest.py: the executor make_settings() defaults to.
default_executor = "inline"


def worker_group(item: Any) -> str:
    """Which tests share a worker of a parallel run (``pytest -n 2``, ``--dist loadgroup``): those that
    share a fixture wider than a test. The dashboard's tests share the e2e package's service, the Ray
    tests the server package's cluster, the rig's own tests their rig; any other test stays with its
    module, whose module-wide fixtures are then made once."""
    parts = Path(str(item.path)).parts
    if "e2e" in parts:
        return "e2e"
    if item.get_closest_marker("ray"):
        return "ray"
    if "franka" in parts and "robots" in parts:
        return "robots-franka"
    return item.nodeid.split("::", 1)[0]
