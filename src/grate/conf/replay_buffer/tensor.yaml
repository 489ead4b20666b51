# In-memory replay buffer (torchrl.data.TensorDictReplayBuffer + LazyTensorStorage).
name: tensor
size: 10000
storage: tensor
scratch_dir: null
compact: true                 # store only what the networks read; edge_mask rebuilt on sampling
