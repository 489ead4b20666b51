# @package _global_
# CPU preset: meant to learn within a few hours on 2 cores. The GRATE architecture at CPU
# size (model=grate_cpu: D = 32, 2 heads), a behaviour-cloning warm start from the utility
# planner (so SAC starts from a sensible policy instead of a random walk), a smaller batch
# and buffer, 2 collection workers, and frequent evaluation and checkpoints.
#   grate-train experiment=cpu out_dir=runs/cpu
#   grate-train experiment=cpu out_dir=runs/cpu resume=true
defaults:
  - override /env: default
  - override /model: grate_cpu
  - override /collector: local

run_name: cpu
total_frames: 200000
threads: 2
numba_threads: 1
collector:
  workers: 2
  frames_per_batch: 64
algorithm:
  batch_size: 32
  init_frames: 1000
  updates_per_episode: 8
  alpha_init: 0.05          # a BC-initialised actor: a large temperature would undo it
  lr_actor: 5.0e-05
  lr_critic: 1.0e-04        # the critic starts from scratch and has to catch up
  critic_warmup_updates: 500
  bc:
    enabled: true
    frames: 4000
    steps: 800
    rounds: 4
replay_buffer:
  size: 5000
eval:
  every_frames: 10000
  map_count: 10
checkpoint:
  every_frames: 10000
  keep_last: 3
