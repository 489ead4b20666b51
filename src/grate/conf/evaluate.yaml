# grate-eval: evaluate a planner with one episode per map.
# Schema: grate.cli.evaluate.EvaluateConfig (typed; unknown or mistyped keys fail).
#   grate-eval planner=utility maps.dir=PATH workers=2 out_dir=results/utility
#   grate-eval -m planner=nearest,utility maps.count=20
defaults:
  - evaluate_schema
  - planner: nearest
  - _self_

map: null              # one map file instead of maps: a ROS map_server YAML (or a PNG)
start: null            # the start on `map`: [x, y] metres in the map frame (a YAML), pixels (a PNG)

maps:
  dir: null            # folder of PNG maps or of map_server YAMLs; null: generated dungeon maps
  count: null          # first `count` maps of the folder / number of generated maps (null: all / 200)
  seed: 0              # seed of the first generated map
  width: 640
  height: 480
  starts: null         # sidecar of starts for a folder of map_server YAMLs (name: [x, y] metres); null: DIR/starts.yaml

# ExplorationEnvConfig without its map_* fields (the maps section replaces them);
# unlisted settings keep the library defaults, e.g. env.sim.graph.min_utility=3.
env:
  max_steps: 128
  sim:
    done_rule: coverage      # benchmark rule: at most sim.coverage_unseen_px (250) free px unseen;
                             # `explored`: explored fraction >= sim.explored_threshold (0.95); `frontier`: none left

# Kinematic time model (grate.sim.kinematics.KinematicsConfig; its defaults apply),
# e.g. kinematics.max_speed_mps=1.5 kinematics.resolution_m_per_px=0.05.
kinematics: {}

out_dir: null          # null: outputs/evaluate/<date>/<time> (multirun: multirun/evaluate/...)
resume: false          # true: finish an interrupted evaluation in out_dir (only the maps missing from episodes.csv)
workers: 1             # worker processes (at least 1)
gif: false             # write GIFs of the first gif_count episodes to out_dir/gifs (and a PNG of each last state)
gif_count: 3
gif_fps: 5.0
gif_max_side: 800      # GIF frames draw larger maps scaled down to this longer side in px (null: full size)
gif_every: 1           # record every n-th step in the GIF (the first and last always)
kalman: false          # Kalman waypoint fusion (needs a planner distribution, e.g. planner.temperature=0.5)
kalman_filter: {}      # grate.transforms.KalmanConfig, e.g. kalman_filter.process_noise=10
progress: true
label: null            # row label in comparison tables

hydra:
  job:
    name: evaluate
    chdir: false
  run:
    dir: ${grate_or:${out_dir},'outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}'}
  sweep:
    dir: ${grate_or:${out_dir},'multirun/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}'}
    subdir: ${hydra.job.num}_${planner.name}
