"""Geometry: the camera conventions, Perspective Fields, photographic terms and camera sampling.

Pure functions of camera parameters; `camera` is the one module that owns the conventions
(docs/conventions.md), and everything else calls it.
"""
