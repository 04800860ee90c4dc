"""Figures and reports. :mod:`~o2diag.report.figures` draws the thesis's figures of the early
stages, :mod:`~o2diag.report.monitor_figures` those of the data and the monitor, with
matplotlib (imported on first use, non-interactive backend, no global style changes);
:mod:`~o2diag.report.html` assembles a workdir into one self-contained HTML file."""
