# Issue 14: force_band_flexible.yml with the vial free on the bench in half the episodes (in its rack
# in the others), so that the skill meets a vial that slides from a push of a few hundredths of a
# newton as well as a held one.
#   scrapelab train --config workflows/training/configs/force_band_flexible_free.yml --seeds 0 1 2 3 4 --out runs/fbfree
preset: cpu_force_band
algo: tqc
env_id: scrapelab/PandaScrape-v0
steps: 8000
env_kwargs:
  scraper: {blade_stiffness: 700.0}
  randomisation:
    vial: {free_probability: 0.5}
