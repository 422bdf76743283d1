"""scrapelab: supervised, learning-based vial scraping with a Franka Panda.

``import scrapelab`` registers the PandaScrape environments with gymnasium.
"""

import workflows  # noqa: F401  (registers the gymnasium ids)

__version__ = "0.1.0"
