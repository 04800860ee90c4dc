"""Figures and reports. :mod:`~o2diag.report.figures` draws the thesis's figures with
matplotlib (imported on first use, non-interactive backend, no global style changes)."""
