"""Figures of one run: the paper's Section 4 figures (paper.py) and the histograms of the
real delays a launch measured (delays.py)."""
