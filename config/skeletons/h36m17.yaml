# Human3.6M 17-joint skeleton (the joint order of the H36M / VideoPose3D 17-keypoint format).
# Parts are listed ordered by child joint index: part k ends at the k-th non-root joint
# (part k ends at joint k + 1), each written [parent, child] for the default root `pelvis`.
name: h36m17
reference_joint: pelvis
joints: [pelvis, r_hip, r_knee, r_ankle, l_hip, l_knee, l_ankle, spine, thorax, neck, head,
         l_shoulder, l_elbow, l_wrist, r_shoulder, r_elbow, r_wrist]
parts:
  - [pelvis, r_hip]         # 0  -> joint 1
  - [r_hip, r_knee]         # 1  -> joint 2
  - [r_knee, r_ankle]       # 2  -> joint 3
  - [pelvis, l_hip]         # 3  -> joint 4
  - [l_hip, l_knee]         # 4  -> joint 5
  - [l_knee, l_ankle]       # 5  -> joint 6
  - [pelvis, spine]         # 6  -> joint 7
  - [spine, thorax]         # 7  -> joint 8
  - [thorax, neck]          # 8  -> joint 9
  - [neck, head]            # 9  -> joint 10
  - [thorax, l_shoulder]    # 10 -> joint 11
  - [l_shoulder, l_elbow]   # 11 -> joint 12
  - [l_elbow, l_wrist]      # 12 -> joint 13
  - [thorax, r_shoulder]    # 13 -> joint 14
  - [r_shoulder, r_elbow]   # 14 -> joint 15
  - [r_elbow, r_wrist]      # 15 -> joint 16
symmetric_parts:            # left/right limb pairs of equal length
  - [[pelvis, r_hip], [pelvis, l_hip]]
  - [[r_hip, r_knee], [l_hip, l_knee]]
  - [[r_knee, r_ankle], [l_knee, l_ankle]]
  - [[thorax, r_shoulder], [thorax, l_shoulder]]
  - [[r_shoulder, r_elbow], [l_shoulder, l_elbow]]
  - [[r_elbow, r_wrist], [l_elbow, l_wrist]]
