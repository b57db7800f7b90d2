# Built-in anatomical landmarks: one rule per landmark, left side only (mirror: true makes the right one).
# A rule: bone (CMU joint name), t (fraction joint -> chain child), dir [along, front, out] in the bone's rest frame,
# optional shift [along, front, out] of the ray origin in bone lengths. See occlu/markers/layout.py and docs/markers.md.
# "front" of the foot and hand is carried over the ankle / elbow from the leg / arm (foot: front = dorsum).
version: 1
name: landmarks
mirror: true
markers:
  # head
  - {name: ARIEL, bone: Head, t: 0.55, dir: [1, 0, 0]}                 # vertex, top of the head
  - {name: LFHD, bone: Head, t: 0.4, dir: [0.1, 1, 0.6]}             # front head, above the temple
  - {name: LBHD, bone: Head, t: 0.4, dir: [0.1, -1, 0.6]}            # back head, level with the front markers
  # spine and chest
  - {name: C7, bone: Neck, t: 0.0, dir: [0.15, -1, 0]}                 # spinous process of the 7th cervical vertebra
  - {name: CLAV, bone: Spine1, t: 0.85, dir: [0, 1, 0]}                # jugular notch
  - {name: STRN, bone: Spine1, t: 0.05, dir: [0, 1, 0]}                           # xiphoid process
  - {name: T10, bone: Spine, t: 0.6, dir: [0, -1, 0]}                  # 10th thoracic vertebra
  - {name: L4, bone: LowerBack, t: 0.1, dir: [0, -1, 0]}               # 4th lumbar vertebra, iliac-crest level
  - {name: RBAK, bone: Spine1, t: 0.45, dir: [0, -1, -0.6]}            # middle of the right scapula (asymmetric)
  # shoulder girdle and arm
  - {name: LSHO, bone: LeftShoulder, t: 0.95, dir: [0, 0, 1]}          # acromio-clavicular joint (out = up here)
  - {name: LFSH, bone: LeftShoulder, t: 0.9, dir: [0, 1, 0.5]}         # front shoulder
  - {name: LBSH, bone: LeftShoulder, t: 0.9, dir: [0, -1, 0.5]}        # back shoulder
  - {name: LUPA, bone: LeftArm, t: 0.5, dir: [0, -0.4, 1]}             # lateral upper arm
  - {name: LELB, bone: LeftArm, t: 0.97, dir: [0, 0, 1]}               # lateral epicondyle of the humerus
  - {name: LIEL, bone: LeftArm, t: 0.97, dir: [0, 0, -1]}              # medial epicondyle
  - {name: LFRM, bone: LeftForeArm, t: 0.5, dir: [0, -0.3, 1]}         # forearm
  - {name: LWRE, bone: LeftForeArm, t: 0.7, dir: [0, -0.7, 1]}         # dorsal forearm above the wrist
  - {name: LOWR, bone: LeftForeArm, t: 0.97, dir: [0, 1, 0]}           # radial styloid (thumb side); = PiG LWRA
  - {name: LIWR, bone: LeftForeArm, t: 0.97, dir: [0, -1, 0]}          # ulnar styloid (little-finger side); = PiG LWRB
  - {name: LIHAND, bone: LeftHand, t: 0.6, shift: [0, -0.45, 0], dir: [0, -0.3, 1]} # back of the hand, 5th metacarpal head (little-finger side, like LIWR)
  - {name: LOHAND, bone: LeftHand, t: 0.9, shift: [0, 0.05, 0], dir: [0, 0.3, 1]} # back of the hand, 2nd metacarpal head (index side, like LOWR)
  - {name: LFIN, bone: LeftHand, t: 0.7, shift: [0, 0.05, 0], dir: [0, 0, 1]}    # PiG finger marker, proximal to the 2nd MCP
  # pelvis
  - {name: LFWT, bone: Hips, t: 0.4, dir: [0, 1, 0.8]}                 # anterior superior iliac spine; = PiG LASI
  - {name: LMWT, bone: Hips, t: 0.8, dir: [0, 0.0, 1]}                   # mid waist, iliac crest
  - {name: LBWT, bone: Hips, t: 0.75, dir: [0, -1, 0.9]}                # back waist
  - {name: LPSI, bone: Hips, t: 0.7, dir: [0, -1, 0.3]}               # posterior superior iliac spine
  # leg and foot
  - {name: LHIP, bone: LeftUpLeg, t: 0.08, dir: [0, 0, 1]}             # greater trochanter
  - {name: LTSH, bone: LeftUpLeg, t: 0.45, dir: [0, 0.3, 1]}           # thigh (lateral, mid)
  - {name: LTHI, bone: LeftUpLeg, t: 0.65, dir: [0, 0, 1]}             # PiG thigh wand position, lower lateral third
  - {name: LKNE, bone: LeftUpLeg, t: 0.98, dir: [0, 0, 1]}             # lateral femoral epicondyle
  - {name: LKNI, bone: LeftUpLeg, t: 0.98, dir: [0, 0, -1]}            # medial femoral epicondyle
  - {name: LSHN, bone: LeftLeg, t: 0.45, dir: [0, 1, 0.3]}             # shin, front of the tibia
  - {name: LTIB, bone: LeftLeg, t: 0.65, dir: [0, 0, 1]}               # lateral shank, lower third
  - {name: LANK, bone: LeftLeg, t: 1.0, dir: [0, 0, 1]}                # lateral malleolus
  - {name: LHEL, bone: LeftFoot, t: 0.0, shift: [0, -0.3, 0], dir: [-1, -0.2, 0]} # back of the heel, low
  - {name: LMT1, bone: LeftFoot, t: 0.95, dir: [0, 0.2, -1]}           # head of the 1st metatarsal (medial)
  - {name: LMT5, bone: LeftFoot, t: 0.95, dir: [0, 0.2, 1]}                       # head of the 5th metatarsal (lateral)
  - {name: LTOE, bone: LeftFoot, t: 1.0, shift: [0, 0, -0.12], dir: [0.2, 1, 0]}                    # toe box, near the tips of the toes (the hand and foot spans: docs/markers.md)
