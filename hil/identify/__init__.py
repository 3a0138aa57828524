"""Identification of the rig's ρ and rotor time constant from logged runs, with the plant's model."""

from .fit import MAX_RELATIVE_SE, SE_METHOD, Fit, identify, predict
from .logs import IdentificationError, Log, load_csv, load_log, load_tlog
from .output import format_table, plot_fits, write_identified_spec

__all__ = [
    "MAX_RELATIVE_SE",
    "SE_METHOD",
    "Fit",
    "IdentificationError",
    "Log",
    "format_table",
    "identify",
    "load_csv",
    "load_log",
    "load_tlog",
    "plot_fits",
    "predict",
    "write_identified_spec",
]
