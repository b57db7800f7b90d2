"""Camera rig presets (YAML, schema in docs/visibility.md), installed with the package so `--layout rig8` works anywhere."""
