"""Benchmarking: evaluate agents on suites and compare their results (DESIGN sections 6, 7 and 9)."""
