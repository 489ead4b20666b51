# Local multi-process collection: torchrl.collectors.MultiSyncCollector over `workers` spawned
# env processes (workers: 0 runs a single-process torchrl.collectors.Collector).
name: local
backend: local
workers: 2
frames_per_batch: 64          # summed over the workers
worker_threads: 1             # torch threads per worker
address: null
num_cpus: null
cpus_per_worker: 1.0
memory_per_worker: null
