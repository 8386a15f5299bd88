# OpenPose BODY_25 skeleton: the BODY_25 keypoint order and names, and its 24-part tree
# (POSE_BODY_25_PAIRS without the extra render-only pairs), root `MidHip`.
# Parts are listed ordered by child joint index for the default root `MidHip` (joint 8 is the
# root, so part k ends at joint k for k <= 7 and at joint k + 1 for k >= 8), each written
# [parent, child].
name: body25
reference_joint: MidHip
joints: [Nose, Neck, RShoulder, RElbow, RWrist, LShoulder, LElbow, LWrist, MidHip,
         RHip, RKnee, RAnkle, LHip, LKnee, LAnkle, REye, LEye, REar, LEar,
         LBigToe, LSmallToe, LHeel, RBigToe, RSmallToe, RHeel]
parts:
  - [Neck, Nose]            # 0  -> joint 0
  - [MidHip, Neck]          # 1  -> joint 1
  - [Neck, RShoulder]       # 2  -> joint 2
  - [RShoulder, RElbow]     # 3  -> joint 3
  - [RElbow, RWrist]        # 4  -> joint 4
  - [Neck, LShoulder]       # 5  -> joint 5
  - [LShoulder, LElbow]     # 6  -> joint 6
  - [LElbow, LWrist]        # 7  -> joint 7
  - [MidHip, RHip]          # 8  -> joint 9
  - [RHip, RKnee]           # 9  -> joint 10
  - [RKnee, RAnkle]         # 10 -> joint 11
  - [MidHip, LHip]          # 11 -> joint 12
  - [LHip, LKnee]           # 12 -> joint 13
  - [LKnee, LAnkle]         # 13 -> joint 14
  - [Nose, REye]            # 14 -> joint 15
  - [Nose, LEye]            # 15 -> joint 16
  - [REye, REar]            # 16 -> joint 17
  - [LEye, LEar]            # 17 -> joint 18
  - [LAnkle, LBigToe]       # 18 -> joint 19
  - [LBigToe, LSmallToe]    # 19 -> joint 20
  - [LAnkle, LHeel]         # 20 -> joint 21
  - [RAnkle, RBigToe]       # 21 -> joint 22
  - [RBigToe, RSmallToe]    # 22 -> joint 23
  - [RAnkle, RHeel]         # 23 -> joint 24
symmetric_parts:            # left/right pairs of equal length
  - [[Neck, RShoulder], [Neck, LShoulder]]
  - [[RShoulder, RElbow], [LShoulder, LElbow]]
  - [[RElbow, RWrist], [LElbow, LWrist]]
  - [[MidHip, RHip], [MidHip, LHip]]
  - [[RHip, RKnee], [LHip, LKnee]]
  - [[RKnee, RAnkle], [LKnee, LAnkle]]
  - [[Nose, REye], [Nose, LEye]]
  - [[REye, REar], [LEye, LEar]]
  - [[RAnkle, RBigToe], [LAnkle, LBigToe]]
  - [[RBigToe, RSmallToe], [LBigToe, LSmallToe]]
  - [[RAnkle, RHeel], [LAnkle, LHeel]]
