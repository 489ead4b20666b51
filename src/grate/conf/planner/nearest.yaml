# Nearest-frontier planner (grate.planners.NearestFrontierPlanner).
defaults:
  - nearest_schema
  - _self_

name: nearest
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
first_hop: path      # path: first node of the shortest path Dijkstra returns; nearest: the nearest slot on a best route
