# Discrete SAC with the paper's settings (grate.training.SACConfig).
name: sac
gamma: 1.0
num_qvalue_nets: 2            # twin Q
target_entropy_weight: 0.05   # target entropy = 0.05 * log(K)
target_entropy: null          # explicit value overrides the weight
alpha_init: 1.0
fixed_alpha: false            # automatic temperature
loss_function: l2
batch_size: 128
init_frames: 2000             # updates start after this many collected steps
updates_per_episode: 8        # gradient steps per finished episode
target_update_interval: 64    # hard copy of the critics into the targets
lr_actor: 5.0e-05
lr_critic: 5.0e-05
lr_alpha: 1.0e-04
max_grad_norm: null
warmup_policy: actor          # before init_frames: actor (sampled) | random (uniform valid slots)
critic_warmup_updates: 0      # first updates train critic + temperature only
critic_pretrain:              # Monte-Carlo returns-to-go of the actor's own episodes, before SAC
  frames: 0                   # env steps collected for it (0: off); they fill the replay buffer
  steps: 2000                 # critic gradient steps on Q(s, a) -> return-to-go
  batch_size: 64
bc:                           # behaviour-cloning warm start (DAgger) from a classical planner
  enabled: false
  planner: utility
  planner_options: {}         # add options with +algorithm.bc.planner_options.decay=0.02
  frames: 4000                # labelled env steps over all rounds
  steps: 600                  # gradient steps over all rounds
  rounds: 4                   # the planner drives with prob. beta * (1 - round / rounds)
  beta: 1.0
  beta_end: null              # prob. in the last round, linear from beta (null: the rule above)
  sample: true                # the actor samples when it drives (false: argmax)
  batch_size: 64
  lr: 3.0e-04
  dataset_size: 20000
  fill_replay_buffer: true    # the stage's transitions also go into the SAC buffer
  anchor_weight: 0.0          # w of KL(warm-start actor || actor) added to the SAC actor loss
  anchor_updates: 0           # w falls linearly to 0 over this many actor updates (0: constant)
  target: probs               # probs: cross-entropy on the teacher's distribution;
                              # scores: centred logits regress score_scale * (max(score, score_floor) - 1)
  score_scale: 30.0
  score_floor: 0.8
  score_unscored: floor       # slots scored 0 (e.g. outside a rollout's candidates): floor, or ignore them
  reference_weight: 0.0       # w of KL(actor as the stage found it || actor) in the stage's loss
  fit_min_explored: 0.0       # fit only the labels of states at least this explored (the rest: reference KL only)
  augment: false              # random reflections / swaps of the robot-centred dx, dy
  rerun: false                # with init_from: run the stage again from the loaded actor
  save_dataset: false         # write the labelled states to out_dir/bc_datasets/<frames>
  datasets: []                # such folders join the stage's dataset (frames=0: fit on them only)
