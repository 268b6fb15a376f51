"""Baseline methods the thesis compares against."""
