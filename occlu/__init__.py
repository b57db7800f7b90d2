"""cmu-occlu: ray-traced marker occlusion for optical motion capture training data."""
__version__ = "0.1.0"
