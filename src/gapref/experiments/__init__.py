"""Experiments on finished runs: reproducing the paper's table, plots and the run report."""
