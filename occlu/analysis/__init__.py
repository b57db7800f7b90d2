"""Analysis of datasets and captures: occlusion statistics, shipped references, KL layout selection, rig sampling, oversampling."""
