# The CMU Graphics Lab 41-marker set, in the label order of the CMU C3D files (e.g. 85_02.c3d).
# CMU's SHN is the lateral shank marker (Plug-in Gait's TIB), RBAC Plug-in Gait's RBAK, HEE the heel.
version: 1
name: cmu41
mirror: true
markers:
  - LFWT
  - LBWT
  - LTHI
  - LKNE
  - {name: LSHN, landmark: LTIB}
  - LANK
  - {name: LHEE, landmark: LHEL}
  - LMT5
  - LTOE
  - CLAV
  - STRN
  - C7
  - T10
  - {name: RBAC, landmark: RBAK}
  - LFHD
  - LBHD
  - LSHO
  - LUPA
  - LELB
  - LFRM
  - {name: LWRA, landmark: LOWR}
  - {name: LWRB, landmark: LIWR}
  - LFIN
order: [LFWT, RFWT, LBWT, RBWT, LTHI, LKNE, LSHN, LANK, LHEE, LMT5, LTOE, RTHI, RKNE, RSHN, RANK, RHEE, RMT5, RTOE,
        CLAV, STRN, C7, T10, RBAC, LFHD, RFHD, LBHD, RBHD, LSHO, LUPA, LELB, LFRM, LWRA, LWRB, LFIN, RSHO, RUPA, RELB,
        RFRM, RWRA, RWRB, RFIN]
