"""Benchmarks: every speed figure the project claims, each beside the alternative a user would otherwise use (``avis bench``)."""
