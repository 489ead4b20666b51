# grate-explore: one episode on a freshly generated dungeon map, written as a GIF.
# Everything of grate-eval applies (schema grate.cli.evaluate.EvaluateConfig), e.g.
#   grate-explore planner=nearest maps.seed=7 out_dir=outputs/explore7
#   grate-explore map=../shared/maps/ros/depot.yaml start=[3.0,7.5] planner=grate env.sim.done_rule=frontier
defaults:
  - evaluate
  - override planner: utility
  - _self_

maps:
  count: 1
  seed: 0
gif: true
gif_count: 1
progress: false
out_dir: outputs/explore

hydra:
  job:
    name: explore
