# Experiment II with a widening curriculum: the start region grows from the top of the vial (inside)
# through a box half-way to the outside start region, to the outside start region itself. Each stage
# is promoted at its success threshold or when its budget runs out; unused budget carries over.
#   scrapelab train --config workflows/training/configs/insert_widening_curriculum.yml --seeds 0 1 2 3 4 --out runs/exp2w
preset: cpu
algo: tqc
env_id: scrapelab/PandaInsertScrape-v0
steps: 16000
curriculum:
  - name: top_of_vial
    start: {low: [0.0, 0.006, 0.050], high: [0.0, 0.006, 0.050]}
    max_steps: 3000
    promote_at: 0.9
  - name: halfway
    start: {low: [-0.010, -0.007, 0.060], high: [0.010, 0.013, 0.0675]}
    max_steps: 5000
    promote_at: 0.8
  - name: outside
    start: {low: [-0.02, -0.02, 0.070], high: [0.02, 0.02, 0.085]}
    max_steps: 8000
