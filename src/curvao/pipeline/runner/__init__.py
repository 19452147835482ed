"""The shared machinery of the stages: the dask cluster, the task runner and its worker
cache, the loops of a stored system."""
