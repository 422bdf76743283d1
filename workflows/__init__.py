"""scrapelab's workflows: the scraping simulation, and (later) training and scraping procedures.

Importing this package registers the gymnasium ids ``scrapelab/PandaScrape-v0`` and
``scrapelab/PandaInsertScrape-v0``.
"""

from gymnasium.envs.registration import register, registry

EPISODE_STEPS = 50
ENV_IDS = ("scrapelab/PandaScrape-v0", "scrapelab/PandaInsertScrape-v0")

for _env_id, _entry in zip(ENV_IDS, ("PandaScrapeEnv", "PandaInsertScrapeEnv"), strict=True):
    if _env_id not in registry:
        register(id=_env_id, entry_point=f"workflows.envs.env:{_entry}", max_episode_steps=EPISODE_STEPS)
