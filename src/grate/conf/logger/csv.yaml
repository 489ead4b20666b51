# torchrl.record.loggers.CSVLogger: out_dir/logs/<exp_name>/scalars/<metric>.csv
name: csv
backend: csv
exp_name: grate
