"""Benchmarks: functions that measure and return figures (the CLI prints them)."""
