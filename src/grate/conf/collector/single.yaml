# Single-process collection (torchrl.collectors.Collector): debugging, tests, smoke runs.
name: single
backend: local
workers: 0
frames_per_batch: 64
worker_threads: 1
address: null
num_cpus: null
cpus_per_worker: 1.0
memory_per_worker: null
