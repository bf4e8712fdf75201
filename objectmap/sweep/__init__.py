"""Config-driven ablations that scale out (issue 7).

A sweep file (:mod:`objectmap.sweep.spec`) names a base configuration,
datasets, a grid and/or zipped lists of dotted config keys, seeds and the
metrics to collect; :mod:`objectmap.sweep.runner` runs every (configuration,
dataset, seed) once — resumably, on a local process pool or on Dask — and
:mod:`objectmap.sweep.results` writes the tables, plots and summary.
"""

from objectmap.lazy import exports_of, lazy_exports

__getattr__ = lazy_exports(__name__, {
    **exports_of("objectmap.sweep.spec", "Sweep", "SweepError", "load_sweep"),
})

__all__ = ["Sweep", "SweepError", "load_sweep"]
