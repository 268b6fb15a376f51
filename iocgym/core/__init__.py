"""Numerical building blocks of iocgym (numpy/scipy only: no gymnasium, no torch)."""
