"""Tiny training budgets: 320 x 240 maps, a one-layer D = 16 model, in-process collection."""

from grate.envs.exploration_env import resolve_config
from grate.training import train_config

TINY_MODEL = {"encoder": "graph_transformer", "name": "tiny", "embed_dim": 16, "num_heads": 2, "num_layers": 1}


def tiny_env(**overrides):
    return resolve_config(
        None,
        {"map_width": 320, "map_height": 240, "max_nodes": 96, "max_steps": 16, "map_count": 1000,
         "map_order": "random", **overrides},
    )


def tiny_config(out_dir=None, **sections):
    """A TrainConfig small enough for a unit test; ``sections`` update its parts."""
    base = {
        "env": tiny_env(),
        "model": dict(TINY_MODEL),
        "algorithm": {"batch_size": 8, "init_frames": 32, "updates_per_episode": 1, "target_update_interval": 4},
        "collector": {"workers": 0, "frames_per_batch": 32},
        "replay_buffer": {"size": 400},
        "eval": {"every_frames": 0, "map_count": 1, "at_end": False},
        "checkpoint": {"every_frames": 64, "keep_last": 2},
        "total_frames": 128,
        "progress": False,
        "seed": 3,
    }
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = {**base[key], **value}
        else:
            base[key] = value
    if out_dir is not None:
        base["out_dir"] = str(out_dir)
    return train_config(base)

