# TARE-style local planner (grate.planners.TareLocalPlanner): greedy set cover of the frontier
# cells seen from the positive-utility nodes in the horizon, ordered by an open route.
defaults:
  - tare_local_schema
  - _self_

name: tare_local
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
horizon: 160.0       # px of path from the robot (twice the sensor range); null: global variant
min_gain: 3          # a viewpoint must add at least this many frontier cells to the cover
decay: 0.015         # lambda per px of the utility fallback beyond the horizon
