"""The environments' own tests: the gymnasium ids are registered for every module here (some call
``gym.make`` themselves)."""

import workflows.envs.registration  # noqa: F401  (registers the environments)
