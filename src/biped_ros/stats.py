"""Sample statistics of the reports: :class:`biped_core.stats.Timings` (kept here for the node packages' imports)."""

from biped_core.stats import PERCENTILES, Timings

__all__ = ["PERCENTILES", "Timings"]
