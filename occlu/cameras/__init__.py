"""Camera rigs: YAML rigs and their cameras, calibration-file importers, triangulation."""
