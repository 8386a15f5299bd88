# Parameters of jointed_motion_node (and jointed_motion_replay), with their defaults.
# Use: ros2 run jointed_motion_ros jointed_motion_node --ros-args --params-file params.yaml
jointed_motion_node:
  ros__parameters:
    # Built-in model (h36m17, coco17, body25) or a skeleton YAML file.
    skeleton: h36m17
    # Joint whose depth arrives on reference_depth; '' = the model's default.
    reference_joint: ''
    # 'seed' = the 1980 algorithm as published; 'robust' = the improved estimator.
    method: robust
    # File where part lower bounds and lengths persist across restarts; '' = off.
    state_file: '$ROS_HOME/jointed_motion_ros/state.yaml'
    # Largest keypoints/depth stamp difference that still pairs (s).
    sync_tolerance: 0.005
    # Keypoints with a lower confidence are treated as missing.
    confidence_threshold: 0.0
    # Camera model: 'perspective' (pinhole) or 'orthographic' (scaled parallel).
    projection: perspective
    # Fallback focal length x (px) until a camera_info arrives.
    fx: 0.0
    # Fallback focal length y (px) until a camera_info arrives.
    fy: 0.0
    # Fallback principal point x (px) until a camera_info arrives.
    cx: 0.0
    # Fallback principal point y (px) until a camera_info arrives.
    cy: 0.0
    # True: keypoints are in the rectified image (P, no distortion); false: raw (K, D).
    keypoints_rectified: false
    # Bound of each pairing buffer (frames waiting for their partner).
    max_pending_frames: 100
    # Seconds an input stamp may go back before it counts as time jumping back.
    time_jump_threshold: 1.0
    # Seconds a stamp may run ahead of the clock (replay: bag time); 0 = no check.
    max_future_stamp: 5.0
    # Reference depth from: 'topic', 'depth_image', 'constant' or 'ground_plane'.
    reference_depth_source: topic
    # Fixed depth (m) of the reference joint for reference_depth_source 'constant'.
    reference_depth: 0.0
    # Side (pixels, odd) of the depth image window whose median is a joint depth.
    depth_image_window: 5
    # Fewest valid pixels in the window, as a fraction of it; else the frame is dropped.
    depth_image_min_valid: 0.3
    # Metres from the seen surface to the joint centre, along the ray, added to the depth.
    depth_image_offset: 0.1
    # Joints whose median depth is the reference's: 'auto', '' (reference) or names a,b,c.
    depth_image_joints: auto
    # True: every joint's depth sample decides its side and refines its depth (robust).
    depth_image_joint_evidence: true
    # Height (m) of the optical centre above the floor, for 'ground_plane'.
    ground_camera_height: 0.0
    # Camera pitch (rad, positive = looking down; no roll), for 'ground_plane'.
    ground_camera_pitch: 0.0
    # Joint that touches the floor; '' = the lowest ankle in the image.
    ground_contact_joint: ''
    # Height (m) of the contact joint centre above the floor (an adult's ankle: 0.08).
    ground_contact_height: 0.08
    # True: climb from the contact joint with learned lengths (experimental); false: side-on.
    ground_use_lengths: false
    # Seconds between state file saves; 0 = save only on reset and shutdown.
    state_save_period: 10.0
    # Seconds between /diagnostics messages; 0 = no diagnostics.
    diagnostics_period: 1.0
    # Publish the 3D skeleton on skeleton_markers for RViz.
    publish_markers: true
    # Joint sphere diameter (m) in skeleton_markers; bones are drawn half as wide.
    marker_scale: 0.04
    # True: follow every <people_namespace>/<id>/keypoints, one track per person id.
    people: false
    # Namespace of the per-person topics <id>/keypoints, <id>/joints_3d, ... (people: true).
    people_namespace: humans/bodies
    # Seconds a person id may be silent before its track is retired (people: true).
    person_timeout: 3.0
    # Retired people whose lengths are remembered (and kept in state_file); 0 = none.
    people_memory: 20
    # Seconds between looks at the ROS graph for new person topics (people: true).
    people_discovery_period: 0.5
    robust:
      # Keypoint noise as an angle (px / focal length); -1 = estimate online, 0 = exact.
      ray_noise: -1.0
      # Keypoint noise angle assumed until the online estimate has data.
      initial_ray_noise: 0.002
      # Keypoint filter acceleration (m/s^2), each joint at 1/8-2x of it; smaller smooths more.
      motion_accel: 10.0
      # Depth-offset filter acceleration (m/s^2) per part: smaller smooths more, lags more.
      offset_accel: 5.0
      # Seconds of evidence weighed before a part switches to its mirror-image track.
      branch_memory: 1.0
      # Evidence margin a mirror-image track needs to be adopted.
      branch_threshold: 2.0
      # Use human joint limits (models with human joint names) to choose reflections.
      joint_limits: true
      # Pool the evidence of the skeleton's symmetric part pairs (equal lengths).
      symmetry: true
      # Weak prior on Human3.6M body proportions (free overall size) for human models.
      length_prior: false
      # Filter the keypoints (causal Kalman) before placing the joints.
      smoothing: true
      # Frames a missing joint is predicted so that the parts below it are still placed.
      max_coast: 15
      # Seconds without frames after which tracking restarts (lengths are kept).
      max_gap: 0.5
      # Share of frames assumed to be gross detector errors in the length likelihood.
      outlier_rate: 0.02
      # Use the learned human pose prior (motion capture) to choose reflections; human models.
      pose_prior: true
      # Undo a detector's left/right label swaps (joints paired by their l_/r_ names).
      label_swaps: true
      # Huber-weighted keypoint filter updates, for heavy-tailed detector errors.
      robust_update: true
      # Place each joint at the accelerations its own track shows (off: motion_accel for all).
      accel_bank: true
      # Publish each part's depth offset weighed by the pose prior's spread of it (humans).
      depth_prior: true
      # Frames each result waits for later ones to choose its sides and smooth it; 0 = causal.
      lag: 0
      # Past frames each result's sides are re-chosen with (prior, motion); 0 and lag 0: off.
      side_window: 3
