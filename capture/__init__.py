"""Markerless motion capture from multi-camera sessions.

Owns: silhouettes by background subtraction, voxel carving, nonlinear spherical shells
(Isomap of volume points), the kinematic model and its motion, and synthetic capture
sessions with ground truth. Pure compute over arrays; results are ``ingest.Motion`` objects.
"""
