"""Robustness campaigns: many SITL flights over a rig's uncertainty, on Dask, and their report."""
