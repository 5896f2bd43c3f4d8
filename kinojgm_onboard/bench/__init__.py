"""Benchmarks: the paper's tables and the speed figures (each prints a table, --json PATH)."""
