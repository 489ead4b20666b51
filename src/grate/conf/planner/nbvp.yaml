# Receding-horizon next-best-view planner (grate.planners.NextBestViewPlanner): a random tree
# in known free space, branches valued by the unknown pixels their vertices would see.
defaults:
  - nbvp_schema
  - _self_

name: nbvp
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
vertices: 40         # tree vertices per decision
step: 30.0           # longest tree edge, px
sample_radius: 160.0 # samples within this many px of the robot
decay: 0.02          # lambda per px of path in gain * exp(-lambda * path)
n_rays: 180          # rays of the simulated scan behind a vertex's gain
min_gain: 150.0      # below this branch value: nearest-frontier fallback
seed: 0              # seed of the tree's samples (with the map name and the step)
