"""scrapelab: supervised, learning-based vial scraping with a Franka Panda.

``import workflows.envs.registration`` registers the PandaScrape environments with gymnasium;
``import scrapelab`` loads nothing heavy (``scrapelab serve`` runs a web process without torch).
"""

__version__ = "0.1.0"
