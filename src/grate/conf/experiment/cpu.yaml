# @package _global_
# CPU preset: meant to learn within a few hours on 2 cores. The GRATE architecture at CPU
# size (model=grate_cpu), a behaviour-cloning warm start from the utility planner (SAC then
# starts from a sensible policy instead of a random walk), a smaller batch (32) and buffer
# (5000), 2 collection workers, evaluation and checkpoints every 5 000 frames.
# Budget on 2 idle cores (measured): warm start ~4 min; then ~2.5 updates/s at batch 32,
# 8 updates per episode, so 12-22 collected frames/s (shorter episodes: more updates per
# frame): 50 000 frames in ~1 h, the full 120 000 in ~2.5 h. Reference on the 20 evaluation
# maps (seeds 1e9 ...): utility planner 1254 px, nearest 1285 px, random 5147 px (success 0 %;
# grate-eval planner=random).
#   grate-train experiment=cpu out_dir=runs/cpu
#   grate-train experiment=cpu out_dir=runs/cpu resume=true     # after an interruption
#   grate-plots runs/cpu
defaults:
  - override /env: default
  - override /model: grate_cpu
  - override /collector: local

run_name: cpu
total_frames: 120000
threads: 2                 # learner torch threads: the collector workers idle while the learner updates
collector:
  workers: 2
  frames_per_batch: 64
algorithm:
  batch_size: 32
  init_frames: 1000
  updates_per_episode: 8
  alpha_init: 0.01          # a BC-initialised actor: a large temperature would undo it
  lr_alpha: 1.0e-03         # lets log(alpha) move ~0.001 per update, i.e. reach the target within the run
  lr_actor: 5.0e-05
  lr_critic: 1.0e-04        # the critic starts from scratch and has to catch up
  critic_warmup_updates: 1000
  bc:                       # DAgger rounds with the planner driving 100, 75, 50, 25 % of the steps
    enabled: true
    temperature: 0.02       # soft labels: equally good first hops share the mass
    frames: 12000
    steps: 2400
    rounds: 4
    lr: 5.0e-04
    dataset_size: 12000
    heldout_maps: 10
replay_buffer:
  size: 5000
eval:
  every_frames: 5000
  map_count: 100
  workers: 2
  at_start: true            # score the warm-started actor before SAC
  untrained: false          # the untrained actor hits the step cap on every map: slow, and known
  keep_policies: true       # out_dir/policies/policy_<frames>.pt, to re-evaluate the curve later
checkpoint:
  every_frames: 5000
  keep_last: 3
