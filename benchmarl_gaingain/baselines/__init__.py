"""Numerical baselines for the distributed LQR experiment (paper ``subsec:lqr_results``)."""
