"""The data model shared by every stage: skeletons and motions, captures, units and axes, marker names, errors, atomic writing."""
