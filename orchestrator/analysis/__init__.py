"""Analysis of run logs: reading MCAP, metrics, figures, reports."""
