"""Missions in: TOML reading, validation and compilation, geography, distance rasters."""
