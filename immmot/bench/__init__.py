"""Benchmarks a user runs from the CLI: ``immmot bench accuracy`` and ``immmot bench speed``."""
