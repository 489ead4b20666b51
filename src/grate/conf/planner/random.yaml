# Random planner (grate.planners.RandomPlanner): a uniform valid neighbour slot each step.
defaults:
  - random_schema
  - _self_

name: random
seed: 0              # the planner's own generator (reproducible with workers=1)
