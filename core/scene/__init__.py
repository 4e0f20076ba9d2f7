"""The data model (COLMAP's ``scene/``): the project, its images, camera rigs, tracks, reconstruction and
step log.

No file format here: :mod:`core.io.project` reads and writes project folders.
"""
