"""Marker layouts: landmark rules bound to a body's surface, placed per frame (and the numba kernel that places them)."""
