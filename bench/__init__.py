"""objectmap's benchmarks and studies; run each from the repository root as
``python -m bench.NAME`` (``make bench`` runs :mod:`bench.run`). Shared helpers
are in :mod:`bench.common`; the real logs are looked up under
``$OBJECTMAP_DATA`` (:mod:`objectmap.datasets`)."""
