"""Interfaces: the command line, the benchmark, figures and run summaries."""
