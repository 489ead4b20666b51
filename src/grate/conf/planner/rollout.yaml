# PRIVILEGED rollout planner (grate.planners.RolloutPlanner): tries every neighbour slot and lets
# the utility planner finish the episode on the simulator (the ground truth) after it; takes
# the slot of the shortest completion. An imitation teacher, never a test-time planner.
defaults:
  - rollout_schema
  - _self_

name: rollout
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
decay: 0.015         # lambda per px of the completing utility planner
horizon: 128         # most moves of one completion
prune: 1.25          # a completion stops at this times the best finished travel
margin: 0.0          # px a completion must save over the utility planner's own to be taken
base: utility        # the planner that completes the episode: utility, or a learned one (grate, ariadne)
checkpoint: null     # the learned base's weights (as planner=grate's; null: the shipped policy)
candidates: null     # complete only the base planner's this many best slots (null: every valid slot)
