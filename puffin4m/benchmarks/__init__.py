"""Benchmarks: Puffin-Und and Puffin-Gen built from held-out panoramas, their scorers, metrics
and plots.
"""
