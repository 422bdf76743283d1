# Issue 14, the most promising attempt so far (docs/results.md, section (c), runs rc*): learn contact
# with the paper's reward first, then keep the force in the band. On 2 seeds the evaluation's peak |F|
# fell from ~170 N to ~75 N within 4,000 force-band steps, still above the 20 N limit: it needs a far
# longer second stage than this 2-core machine gave it.
#   scrapelab train --config workflows/training/configs/force_band_after_contact.yml --seeds 0 1 2 3 4 --out runs/fb_after_contact
preset: cpu
algo: tqc
env_id: scrapelab/PandaScrape-v0
steps: 8000
curriculum:
  - name: contact
    start: {low: [0.0, 0.006, 0.050], high: [0.0, 0.006, 0.050]}
    max_steps: 2500
  - name: force_band
    start: {low: [0.0, 0.006, 0.050], high: [0.0, 0.006, 0.050]}
    max_steps: 5500
    reward: {variant: force_band}
