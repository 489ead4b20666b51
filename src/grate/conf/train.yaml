# grate-train: discrete SAC on the exploration env (grate.training).
# Schema: grate.cli.train.TrainSchema, a typed mirror of grate.training.TrainConfig
# (unknown or mistyped keys fail with their name).
#   grate-train experiment=smoke out_dir=runs/smoke
#   grate-train experiment=cpu out_dir=runs/cpu            # add resume=true to continue
#   grate-train experiment=paper collector=ray collector.address=auto out_dir=runs/paper
defaults:
  - train_schema
  - env: default
  - model: grate
  - algorithm: sac
  - collector: local
  - replay_buffer: tensor
  - logger: csv
  - _self_
  - experiment: null     # smoke | cpu | paper (presets override the sections above)

total_frames: 1500000    # collected env steps (all workers); the paper converged after ~12k episodes
seed: 0
out_dir: null            # null: outputs/train/<date>/<time>
resume: false            # continue from the newest checkpoint in out_dir/checkpoints
init_from: null          # or continue from this checkpoint file when out_dir has none (no buffer needed)
device: cpu              # learner device (networks, loss); collection runs on CPU
threads: null            # learner torch threads (null: torch's default)
progress: true           # tqdm bar
run_name: default

# Greedy evaluation on held-out maps through grate.evaluation (grate.training.EvalConfig).
eval:
  every_frames: 20000
  map_count: 20
  map_seed: 1000000000   # generated eval maps: seeds [map_seed, map_seed + map_count)
  map_dir: null          # or a folder of PNG maps (e.g. the benchmark test set)
  done_rule: coverage    # the benchmark rule
  max_steps: null        # null: env.max_steps
  workers: 1
  at_start: false        # true: also score the actor before the first update (and before the warm start)
  untrained: true        # with at_start: score the untrained actor too (the slowest evaluation)
  at_end: true
  keep_policies: false   # export each evaluated actor to out_dir/policies/policy_<frames>.pt

# Checkpoints in out_dir/checkpoints (grate.training.CheckpointConfig).
checkpoint:
  every_frames: 20000
  keep_last: 3
  save_buffer: true      # the replay buffer beside the newest checkpoint (exact resume)
  at_end: true

hydra:
  job:
    name: train
    chdir: false
  run:
    dir: ${grate_or:${out_dir},'outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}'}
  sweep:
    dir: ${grate_or:${out_dir},'multirun/train/${now:%Y-%m-%d}/${now:%H-%M-%S}'}
    subdir: ${hydra.job.num}
