"""Campaigns run: sampling, the jit/vmap/scan engine, the chunk runner, the results folder."""
