# Learned planner (grate.planners.learned): the grate actor, greedy.
#   grate-eval planner=grate                                    # the policy shipped in grate.policies
#   grate-eval planner=grate planner.checkpoint=runs/cpu/policy.pt
defaults:
  - grate_schema
  - _self_

name: grate
checkpoint: null     # policy.pt export or training checkpoint; null: the shipped policy; untrained: fresh weights
model: null          # expected model preset in the checkpoint; null: the file's
temperature: 1.0     # probs = softmax(logits / temperature); the greedy action ignores it, Kalman fusion reads it
utility_prior: 0.0   # beta: + beta * log(utility planner score) on the policy's log-probabilities; 0: the policy alone
first_hop: policy     # nearest: step to the nearest valid neighbour straight on the way to the chosen one
average_reflections: false   # true: act on the mean log-probabilities over the 8 reflections of the robot-centred coordinates
loop_guard:          # nearest-frontier fallback while the greedy policy circles (grate.planners.guard)
  enabled: true      # false: the policy alone
  window: 16         # decisions of position history
  max_visits: 2      # the next node was stood on this often within the window: a loop
  hold: 4            # decisions the fallback then drives
  fallback: nearest
  far_frontier_px: null  # the fallback also drives while every frontier is farther (px); grate-eval: 300 on maps larger than the view
