"""Trip-length and MFD calibration in SUMO (Section III-C of Di et al.): ``mixflow calibrate``.

The SUMO-specific parts (network, demand files, running, parsing) sit at the edge
(:mod:`.network`, :mod:`.demand`, :mod:`.sumo`, :mod:`.runner`, :mod:`.parse`); the statistics
(:mod:`.stats`: eq. (13) fit, trip-length averages, flagging, the scenario writer) are pure
functions that need neither SUMO nor its output files.  docs/calibration.md describes the method.
"""

from mixflow.calibration.stats import (
    FlagLimits,
    MFDFit,
    average_trip_lengths,
    calibrated_scenario,
    first_completed,
    fit_mfd,
    flag_run,
    mfd_speed,
)

__all__ = [
    "FlagLimits",
    "MFDFit",
    "average_trip_lengths",
    "calibrated_scenario",
    "first_completed",
    "fit_mfd",
    "flag_run",
    "mfd_speed",
]
