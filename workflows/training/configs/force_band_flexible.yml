# Issue 14: the force-band reward on a flexible blade (scraper.blade_stiffness, about 5 N per mm
# pushed against the glass). With a rigid blade a step into the wall is ~64 N/mm, so exploration
# noise alone crosses the 20 N limit (docs/results.md, section (c)); with a flexible one the force is
# what the pushing has accumulated, a few newtons a step, and the policy can regulate it.
#   scrapelab train --config workflows/training/configs/force_band_flexible.yml --seeds 0 1 2 3 4 --out runs/fbflex
preset: cpu_force_band
algo: tqc
env_id: scrapelab/PandaScrape-v0
steps: 8000
env_kwargs:
  scraper: {blade_stiffness: 700.0}
