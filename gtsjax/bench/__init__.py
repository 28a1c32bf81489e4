"""Benchmarks behind `gtsjax bench ...` (figures recorded in docs/benchmarks.md)."""
