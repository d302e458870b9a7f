"""Benchmarks: ``python -m jaxtrust.bench env|train|coplay|gated [--json]``."""
