"""Offline stage: gait waypoints, edge candidates, dynamic programming, HDF5 graph files."""
