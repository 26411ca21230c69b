"""Engine version: part of every cache key and of every result's provenance."""

__version__ = "0.1.0"
