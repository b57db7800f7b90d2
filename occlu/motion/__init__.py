"""Motion operations: windows and resampling, retargeting onto the body's skeleton, built-in motions."""
