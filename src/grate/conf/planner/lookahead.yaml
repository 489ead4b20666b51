# Lookahead on a predicted map (grate.planners.LookaheadPlanner): a network completes the
# belief near its known region, and the rollout planner simulates the utility planner's
# completions on that imagined map after each candidate move. Reads only the belief.
defaults:
  - lookahead_schema
  - _self_

name: lookahead
temperature: 0.0     # 0: greedy; > 0 also emits probs/logits over the neighbour slots
completion: null     # map-completion network file (null: the one shipped with the package)
reach: 80.0          # px beyond the known region that the imagined map extends
threshold: 0.5       # probability above which an unknown block is imagined free
candidates: 8        # complete only the utility planner's this many best slots (null: all)
margin: 0.0          # px a completion must save over the utility planner's own to be taken
decay: 0.015         # lambda per px of the completing utility planner
horizon: 128         # most moves of one completion
prune: 1.25          # a completion stops at this times the best finished travel
policy: null         # grate / ariadne: the completions weigh that learned planner's distribution instead of deciding alone
checkpoint: null     # the policy's file; null: the shipped one
weight: 64.0         # beta in log(pi) + beta * log(completion score)
search_unseen_px: null  # with a policy: complete only once the imagined map holds at most this many unseen free px; the policy alone before (null: always)
loop_guard:          # nearest-frontier fallback while the robot circles (with a policy only; grate.planners.guard)
  enabled: true
  window: 16
  max_visits: 2
  hold: 4
  fallback: nearest
  far_frontier_px: null
