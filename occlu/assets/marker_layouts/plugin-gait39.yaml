# Vicon Plug-in Gait full body, 39 markers.
version: 1
name: plugin-gait39
mirror: true
markers:
  - LFHD
  - LBHD
  - C7
  - T10
  - CLAV
  - STRN
  - RBAK
  - LSHO
  - LUPA
  - LELB
  - LFRM
  - {name: LWRA, landmark: LOWR}
  - {name: LWRB, landmark: LIWR}
  - LFIN
  - {name: LASI, landmark: LFWT}
  - {name: LPSI, landmark: LPSI}
  - LTHI
  - LKNE
  - LTIB
  - LANK
  - {name: LHEE, landmark: LHEL}
  - LTOE
order: [LFHD, RFHD, LBHD, RBHD, C7, T10, CLAV, STRN, RBAK, LSHO, LUPA, LELB, LFRM, LWRA, LWRB, LFIN, RSHO, RUPA,
        RELB, RFRM, RWRA, RWRB, RFIN, LASI, RASI, LPSI, RPSI, LTHI, LKNE, LTIB, LANK, LHEE, LTOE, RTHI, RKNE, RTIB,
        RANK, RHEE, RTOE]
