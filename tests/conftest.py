"""Suite-wide settings."""

import os

import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One torch thread per test worker: with one worker per core, more threads only make the
    # workers' small networks contend (training tests ran ~10x slower beside a busy worker).
    torch.set_num_threads(1)
