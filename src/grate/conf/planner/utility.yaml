# Utility planner (grate.planners.UtilityPlanner): maximise utility * exp(-decay * path cost).
defaults:
  - utility_schema
  - _self_

name: utility
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
decay: 0.015         # lambda, per pixel of path cost (utility halves every 46 px of path)
first_hop: path      # path: first node of the shortest path Dijkstra returns; nearest: the nearest slot on a best route
