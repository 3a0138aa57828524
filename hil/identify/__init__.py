"""Identification of the rig's ρ from logged runs, with the plant's model."""

from .fit import IdentificationError, Log, identify, load_csv, load_tlog, plot_fits, write_identified_spec

__all__ = ["IdentificationError", "Log", "identify", "load_csv", "load_tlog", "plot_fits", "write_identified_spec"]
