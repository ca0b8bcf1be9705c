"""Analysis: metrics of a run, linearised loops."""
