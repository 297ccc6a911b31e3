"""Sweeps: many ordinary runs of ``cosim.loop.run`` described by a TOML spec, one row each in a Parquet table.

``spec`` reads and checks a spec and expands it into points; ``table`` holds the results (Parquet and CSV,
configuration hashes, resume); ``point`` turns one point into one row, whatever happens in it; ``engine``
runs functions on a local process pool or a Dask cluster, whose processes ``worker`` sets up; ``runner`` ties
them into ``run_sweep``.
"""
