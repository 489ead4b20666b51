# Memory-mapped replay buffer (torchrl.data.LazyMemmapStorage) for buffers larger than RAM.
name: memmap
size: 10000
storage: memmap
scratch_dir: null             # null: a temporary folder
compact: true
