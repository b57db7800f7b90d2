"""Capture-level solving: a whole real take in, a calibrated skeleton and gap-filled markers out.

Rooms: classical gap fills (:mod:`solver.capture.fills`), the hold-out protocol that measures them
(:mod:`solver.capture.holdout`), subject calibration and the kinematic fit (:mod:`solver.capture.kinematic`).
"""
