# Ray collection (torchrl.collectors.distributed.RayCollector); needs `pip install 'grate[ray]'`.
# address: null starts a local Ray instance with num_cpus CPUs (no GPUs, no dashboard);
# address: auto (or ray://host:10001) joins an existing cluster.
name: ray
backend: ray
workers: 2                    # remote collectors
frames_per_batch: 64
worker_threads: 1
address: null
num_cpus: null                # local instance: null = workers * cpus_per_worker
cpus_per_worker: 1.0
memory_per_worker: null       # bytes reserved per remote collector
