# Experiment II with the paper's own two-stage curriculum (top of the vial, then outside), steadied
# (issue 14, item 5): when the outside stage begins, the automatic entropy coefficient is restarted
# (the policy that mastered the top-of-vial start has let its exploration noise shrink), and the
# final stage's learning rate decays so that it settles instead of forgetting. The best evaluation on
# the final task is exported, as always.
#   scrapelab train --config workflows/training/configs/insert_paper_curriculum_steadied.yml --seeds 0 1 2 3 4 --out runs/exp2p
preset: cpu
algo: tqc
env_id: scrapelab/PandaInsertScrape-v0
steps: 16000
curriculum:
  - name: top_of_vial
    start: {low: [0.0, 0.006, 0.050], high: [0.0, 0.006, 0.050]}
    max_steps: 8000
    promote_at: 0.9
  - name: outside
    start: {low: [-0.02, -0.02, 0.070], high: [0.02, 0.02, 0.085]}
    max_steps: 8000
    ent_coef_reset: 0.1
    learning_rate_end: 1.0e-4
