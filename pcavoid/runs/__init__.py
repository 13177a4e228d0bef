"""Runs: many tasks (a sweep's logs, a study's worlds) retried, saved for ``--resume``, and run
here, in processes (``--jobs``) or on Dask (``--scheduler``)."""
