# torchrl.record.loggers.TensorboardLogger (needs `pip install 'grate[tensorboard]'`):
# tensorboard --logdir out_dir/logs
name: tensorboard
backend: tensorboard
exp_name: grate
