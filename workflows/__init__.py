"""scrapelab's workflows: the scraping simulation, training, scraping runs and their telemetry.

Importing this package loads nothing heavy (the web process imports the parameter models below it);
``import workflows.envs.registration`` registers the gymnasium ids ``scrapelab/PandaScrape-v0`` and
``scrapelab/PandaInsertScrape-v0``.
"""

EPISODE_STEPS = 50
ENV_IDS = ("scrapelab/PandaScrape-v0", "scrapelab/PandaInsertScrape-v0")
