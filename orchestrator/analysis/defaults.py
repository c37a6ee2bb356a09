"""Defaults of the analysis (light: the command line reads them without importing numpy)."""

DEFAULT_BAND = 0.005  # settling band of the slot error [m]
DEFAULT_STEADY_FRACTION = 0.2  # steady window: this last fraction of the run
DEFAULT_FC = 10.0  # cut-off of the chattering spectrum [Hz]
MANY_FOLLOWERS = 8  # above this many followers figures draw bands and tables summarise
SUMMARY_WORST = (
    5  # the worst followers (or links) a summary table shows, with the median and the best
)
