"""``formation sweep``: a grid of runs into one CSV. grid.py holds what every other file
shares (the grid, a row's cells, a chunk, ``SweepError``); plan.py what is left to run and on
which engine; run.py runs it and writes results.csv; engine.py is a chunk's work (in a worker
process or on a Dask worker); cluster.py sends chunks to Dask; plots.py draws the results."""
