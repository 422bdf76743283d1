"""Importing this module registers the PandaScrape environments with gymnasium (once per process)."""

from gymnasium.envs.registration import register, registry

from workflows import ENV_IDS, EPISODE_STEPS

for _env_id, _entry in zip(ENV_IDS, ("PandaScrapeEnv", "PandaInsertScrapeEnv"), strict=True):
    if _env_id not in registry:
        register(id=_env_id, entry_point=f"workflows.envs.env:{_entry}", max_episode_steps=EPISODE_STEPS)
