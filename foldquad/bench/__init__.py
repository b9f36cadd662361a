"""Benchmarks (``foldquad bench plant|mpc|run``); each prints figures and ratios against a
baseline measured in the same run.
"""
