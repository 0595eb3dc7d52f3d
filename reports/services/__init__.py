"""Run services of the suite: executors (-j, --dask), the run hooks, baselines and history."""
