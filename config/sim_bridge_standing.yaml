# sim_bridge, standing scene: G1 standing on the ground, no seat, no wall.
# ROS 2 parameter file (same keys as sim_bridge.yaml; see there for units and comments):
#   sim_bridge --ros-args --params-file config/sim_bridge_standing.yaml
sim_bridge:
  ros__parameters:
    step_mode: lockstep
    command_timeout: 0.02      # s, realtime: oldest command applied (see sim_bridge.yaml)
    lockstep_timeout: 3.0      # s (wall), see sim_bridge.yaml
    hold:                      # the safe hold, see sim_bridge.yaml
      kp_max: 300.0
      kp_cap: 0.1
      kd_cap: 0.25
      gravity_compensation: true
    idle_publish_period: 0.1
    standard_topics_every: 10  # /joint_states, /base_state every n-th step (100 Hz)
    clock_every: 10            # /clock every n-th step (100 Hz; /robot_state: every step)
    frame_id: world
    scene:
      dt: 0.001
      gravity: -9.81
      solver_iterations: 50
      clip_torque: true
      gui: false
      ground:
        friction: 1.0
        restitution: 0.0
        contact_stiffness: 0.0
        contact_damping: 0.0
      seat:
        enabled: false
      wall:
        enabled: false
      robot:
        base_position: [0.0, 0.0, 0.8005]   # pelvis frame; feet ~1 mm above the ground
        base_rpy: [0.0, 0.0, 0.0]
        posture:                            # rad: knees slightly bent, feet flat
          left_hip_pitch_joint: -0.1
          right_hip_pitch_joint: -0.1
          left_knee_joint: 0.3
          right_knee_joint: 0.3
          left_ankle_pitch_joint: -0.2
          right_ankle_pitch_joint: -0.2
          left_shoulder_roll_joint: 0.2
          right_shoulder_roll_joint: -0.2
          left_elbow_joint: 0.9
          right_elbow_joint: 0.9
        surface:
          friction: 1.0
          restitution: 0.0
          contact_stiffness: 0.0
          contact_damping: 0.0
        # m: collide with reduced convex hulls, at most this much inside the meshes'
        # hulls (a step costs ~0.55x; contacts and the seated state unchanged to 0.1 mm).
        # 0: the original meshes.
        hull_tolerance: 0.001
        collision_links:        # see sim_bridge.yaml: legs, pelvis and the fingertip
          - pelvis_contour_link
          - left_hip_pitch_link
          - left_hip_roll_link
          - left_hip_yaw_link
          - left_knee_link
          - left_ankle_pitch_link
          - left_ankle_roll_link
          - right_hip_pitch_link
          - right_hip_roll_link
          - right_hip_yaw_link
          - right_knee_link
          - right_ankle_pitch_link
          - right_ankle_roll_link
          - right_hand_contact
      contact_links:
        - left_ankle_roll_link
        - right_ankle_roll_link
        - right_hand_contact
      extra_mass:
        torso_link: 0.0
