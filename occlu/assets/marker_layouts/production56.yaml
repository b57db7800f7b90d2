# The 56-marker set of MoCap-Solver / OpenMoCap, in their order: the Vicon production 53 (SFU) plus L4, LTSH, RTSH.
# Where the production set's own convention differs from the anatomical landmark of the same name, the rule is given
# here, measured on the two production-53 captures in ../shared/data (squat.c3d, the SFU jog; docs/markers.md,
# "Checked against real captures"): head markers on a band round the widest part of the head (front-front 17 cm,
# front-back 12-14 cm apart), and LHIP on the lateral thigh 19-22 cm above LKNE, not on the greater trochanter.
version: 1
name: production56
mirror: true
markers: [ARIEL, C7, CLAV, L4, STRN, T10,
          {name: LFHD, bone: Head, t: 0.4, dir: [0.1, 0.9, 1]},
          {name: LBHD, bone: Head, t: 0.4, dir: [0.1, -0.9, 1]},
          LFSH, LBSH, LUPA, LELB, LIEL, LWRE, LOWR, LIWR, LIHAND, LOHAND, LFWT, LMWT, LBWT,
          {name: LHIP, bone: LeftUpLeg, t: 0.45, dir: [0, 0.6, 1]},
          {name: LTSH, bone: LeftUpLeg, t: 0.2, dir: [0, 0, 1]},      # OpenMoCap's extra marker: upper lateral thigh
          LKNE, LKNI, LSHN, LANK, LHEL, LMT1, LMT5, LTOE]
order: [ARIEL, C7, CLAV, L4, LANK, LBHD, LBSH, LBWT, LELB, LFHD, LFSH, LFWT, LHEL, LHIP, LIEL, LIHAND, LIWR, LKNE,
        LKNI, LMT1, LMT5, LMWT, LOHAND, LOWR, LSHN, LTOE, LTSH, LUPA, LWRE, RANK, RBHD, RBSH, RBWT, RELB, RFHD, RFSH,
        RFWT, RHEL, RHIP, RIEL, RIHAND, RIWR, RKNE, RKNI, RMT1, RMT5, RMWT, ROHAND, ROWR, RSHN, RTOE, RTSH, RUPA,
        RWRE, STRN, T10]
