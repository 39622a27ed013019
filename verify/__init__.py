"""Missions and campaigns in, verdicts and Parquet out."""

__version__ = "0.1.0"
