"""Reports: run plots and results folders, the study report, the sweep report."""
