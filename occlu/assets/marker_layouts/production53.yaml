# The Vicon production set of 53 markers (SFU database, squat.c3d): production56 without L4, LTSH, RTSH.
version: 1
name: production53
base: production56
drop: [L4, LTSH, RTSH]
