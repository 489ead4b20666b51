# PRIVILEGED oracle (grate.planners.OraclePlanner): reads the ground truth; the floor of
# Table 1 and an imitation teacher, never a test-time planner. Greedy set cover of the
# unseen free pixels by the nodes' ground-truth scans, ordered by an open route.
defaults:
  - oracle_schema
  - _self_

name: oracle
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
