"""The runs stage: tasks, the --resume store, processes and Dask."""
