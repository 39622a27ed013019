"""Figures and reports. Reads result files; never runs the engine and imports nothing of ours."""
