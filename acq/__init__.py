"""Acquisition: devices (real and twin), clocks, the recorder (MCAP + Parquet) and the ``acq`` CLI."""
