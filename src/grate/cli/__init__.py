"""The command-line apps, the only place that uses Hydra.

* ``grate-train`` -- :mod:`grate.cli.train` (discrete SAC with ``conf/train.yaml``).
* ``grate-eval`` -- :mod:`grate.cli.evaluate` (one episode per map, ``conf/evaluate.yaml``).
* ``grate-explore`` -- :mod:`grate.cli.explore` (one episode and a GIF, ``conf/explore.yaml``).
* ``grate-plots`` -- :mod:`grate.cli.plots` (learning curves of a run).
* ``grate-tables`` -- :mod:`grate.cli.tables` (comparison tables of evaluations).

:mod:`grate.cli.config` generates the typed schemas from the library's dataclasses and
finds the YAML folder. Nothing here is imported by the library.
"""
