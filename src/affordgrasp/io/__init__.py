"""File formats only: point clouds (PCD, PLY, NumPy, text), images, and writes that are atomic."""
