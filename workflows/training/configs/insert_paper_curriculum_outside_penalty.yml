# Experiment II with the paper's two-stage curriculum (`--curriculum`: top of the vial, then the
# outside start) and the paper's reward plus `outside_penalty`: R_contact also while the tip is below
# the rim outside the glass, where the paper's reward lets a seed keep a blade lowered beside the vial
# (docs/results.md (b)).
#   scrapelab train --config workflows/training/configs/insert_paper_curriculum_outside_penalty.yml \
#     --curriculum --steps 32000 --seeds 0 1 2 3 4 --final-eval-episodes 100 --out runs/exp2_outside
preset: cpu
algo: tqc
env_id: scrapelab/PandaInsertScrape-v0
env_kwargs:
  reward:
    outside_penalty: true
