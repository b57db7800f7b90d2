"""The two command-line tools, `cmu-occlu` and `mocap-solve`: thin click front ends over the library."""
