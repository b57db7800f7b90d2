"""The generator: plan per-sequence work, run one sequence through every stage, write resumable parts, merge, export."""
