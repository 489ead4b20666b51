# @package _global_
# End-to-end smoke run: tiny maps, tiny model, a few hundred frames, a few updates, one
# evaluation and two checkpoints; under 3 minutes on a laptop.
#   grate-train experiment=smoke out_dir=runs/smoke
defaults:
  - override /env: small
  - override /model: grate_cpu
  - override /collector: single

run_name: smoke
total_frames: 256
env:
  max_steps: 32
collector:
  frames_per_batch: 64
algorithm:
  batch_size: 16
  init_frames: 128
  updates_per_episode: 1
replay_buffer:
  size: 1000
eval:
  every_frames: 0          # only at the end
  map_count: 2
checkpoint:
  every_frames: 128
  keep_last: 2
