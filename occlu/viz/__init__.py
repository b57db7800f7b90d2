"""Every picture: body and marker renders, dataset frames and GIFs, statistics and selection plots."""
