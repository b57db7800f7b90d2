"""The OpenMoCap solver: the network, its training and evaluation (this package), and capture-level solving of real takes (:mod:`solver.capture`)."""
