"""Report helpers for the scripts: the ones of :mod:`sos_nav.reports`, importable from scripts/."""

from sos_nav.reports import markdown_table, plot_trajectories, publish, write_csv

__all__ = ["markdown_table", "plot_trajectories", "publish", "write_csv"]
