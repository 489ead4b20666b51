# Learned planner (grate.planners.learned): the ariadne actor, greedy.
#   grate-eval planner=ariadne planner.checkpoint=runs/cpu/policy.pt
defaults:
  - ariadne_schema
  - _self_

name: ariadne
checkpoint: null     # policy.pt export or training checkpoint; null: the shipped policy (none yet:
                     # untrained weights, with a warning); untrained: fresh weights
model: null          # expected model preset in the checkpoint; null: the file's
