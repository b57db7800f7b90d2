# The CMU Graphics Lab 41-marker set, in the label order of the CMU C3D files (e.g. 85_02.c3d).
# CMU's SHN is the lateral shank marker (Plug-in Gait's TIB), RBAC Plug-in Gait's RBAK, HEE the heel.
version: 1
name: cmu41
mirror: true
markers:
  - LFWT
  - {name: LBWT, bone: Hips, t: 0.7, dir: [0, -1, 0.55]}   # back waist: 9 cm apart in the CMU captures, near the PSIS
  - {name: LTHI, bone: LeftUpLeg, t: 0.5, dir: [0, 0, 1]}   # lateral mid-thigh (CMU: 15-21 cm above LKNE)
  - LKNE
  - {name: LSHN, bone: LeftLeg, t: 0.45, dir: [0, 0, 1]}    # CMU's shin marker: lateral shank, mid
  - LANK
  - {name: LHEE, landmark: LHEL}
  - LMT5
  - LTOE
  - CLAV
  - STRN
  - C7
  - T10
  - {name: RBAC, landmark: RBAK}
  - {name: LFHD, bone: Head, t: 0.4, dir: [0.1, 0.9, 1]}    # head band: 13-17 cm apart across, 11-13 front-back
  - {name: LBHD, bone: Head, t: 0.4, dir: [0.1, -0.9, 1]}
  - LSHO
  - LUPA
  - LELB
  - LFRM
  - {name: LWRA, landmark: LOWR, offset: 0.035}   # ends of a wrist bar: 13-15 cm apart in the CMU captures
  - {name: LWRB, landmark: LIWR, offset: 0.035}
  - LFIN
order: [LFWT, RFWT, LBWT, RBWT, LTHI, LKNE, LSHN, LANK, LHEE, LMT5, LTOE, RTHI, RKNE, RSHN, RANK, RHEE, RMT5, RTOE,
        CLAV, STRN, C7, T10, RBAC, LFHD, RFHD, LBHD, RBHD, LSHO, LUPA, LELB, LFRM, LWRA, LWRB, LFIN, RSHO, RUPA, RELB,
        RFRM, RWRA, RWRB, RFIN]
