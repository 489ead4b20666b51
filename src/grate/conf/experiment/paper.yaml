# @package _global_
# The paper's setting: the GRATE model, 16 parallel collection workers, and the SAC
# defaults of conf/algorithm/sac.yaml (twin Q, auto temperature, target entropy 0.05 log K,
# gamma 1, batch 128, buffer 10 000, updates after 2 000 steps, 8 updates per episode,
# lr 5e-5 / 5e-5 / 1e-4, hard target copy every 64 updates). Meant for a GPU learner
# (device=cuda) and a multi-core machine or a Ray cluster (collector=ray).
defaults:
  - override /env: default
  - override /model: grate
  - override /collector: local

run_name: paper
total_frames: 1500000
collector:
  workers: 16
  frames_per_batch: 256
eval:
  every_frames: 50000
  map_count: 50
checkpoint:
  every_frames: 50000
