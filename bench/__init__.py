"""Benchmarks (``python -m bench``); not unit tests."""
