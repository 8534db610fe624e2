"""Rotations, cameras and Procrustes alignment: the one set of conventions used everywhere."""
