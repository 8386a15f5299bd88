# COCO 17-keypoint skeleton (the COCO keypoint order, as output by most 2D detectors).
#
# COCO defines no joint tree and has no neck or pelvis keypoint, and this package uses no
# virtual joints, so the spanning tree is our choice. Root: `l_hip` (a joint whose depth is
# easy to measure, and rigidly tied to the pelvis).
#   l_hip ─ r_hip                       pelvis width
#   l_hip ─ l_shoulder, r_hip ─ r_shoulder   left / right side of the torso
#   shoulders ─ elbows ─ wrists         arms
#   hips ─ knees ─ ankles               legs
#   l_shoulder ─ nose                   the head hangs off the left shoulder (the only part that
#                                       is not rigid for a real person: the neck bends)
#   nose ─ l_eye ─ l_ear, nose ─ r_eye ─ r_ear   the face (rigid)
# Parts are listed ordered by child joint index for the default root `l_hip` (joint 11 is the
# root, so part k ends at joint k for k <= 10 and at joint k + 1 for k >= 11), each written
# [parent, child].
name: coco17
reference_joint: l_hip
joints: [nose, l_eye, r_eye, l_ear, r_ear, l_shoulder, r_shoulder, l_elbow, r_elbow,
         l_wrist, r_wrist, l_hip, r_hip, l_knee, r_knee, l_ankle, r_ankle]
parts:
  - [l_shoulder, nose]      # 0  -> joint 0
  - [nose, l_eye]           # 1  -> joint 1
  - [nose, r_eye]           # 2  -> joint 2
  - [l_eye, l_ear]          # 3  -> joint 3
  - [r_eye, r_ear]          # 4  -> joint 4
  - [l_hip, l_shoulder]     # 5  -> joint 5
  - [r_hip, r_shoulder]     # 6  -> joint 6
  - [l_shoulder, l_elbow]   # 7  -> joint 7
  - [r_shoulder, r_elbow]   # 8  -> joint 8
  - [l_elbow, l_wrist]      # 9  -> joint 9
  - [r_elbow, r_wrist]      # 10 -> joint 10
  - [l_hip, r_hip]          # 11 -> joint 12
  - [l_hip, l_knee]         # 12 -> joint 13
  - [r_hip, r_knee]         # 13 -> joint 14
  - [l_knee, l_ankle]       # 14 -> joint 15
  - [r_knee, r_ankle]       # 15 -> joint 16
symmetric_parts:            # left/right pairs of equal length
  - [[nose, l_eye], [nose, r_eye]]
  - [[l_eye, l_ear], [r_eye, r_ear]]
  - [[l_hip, l_shoulder], [r_hip, r_shoulder]]
  - [[l_shoulder, l_elbow], [r_shoulder, r_elbow]]
  - [[l_elbow, l_wrist], [r_elbow, r_wrist]]
  - [[l_hip, l_knee], [r_hip, r_knee]]
  - [[l_knee, l_ankle], [r_knee, r_ankle]]
