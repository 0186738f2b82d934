"""Simulated hardware for tests, benchmarks and the embedded default printer (``mock://``)."""
