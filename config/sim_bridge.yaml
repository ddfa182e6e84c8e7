# sim_bridge: the PyBullet world of the paper's scene (PAPER.md section 4): G1 seated in
# front of a wall. ROS 2 parameter file; nested keys are dotted parameter names
# (scene.wall.x). Lengths m, masses kg, angles rad, stiffness N/m, damping N s/m.
# Types, defaults, ranges, read-only: sim_bridge_pkg/bridge_config.py SCHEMA (this file
# agrees with it). Applied at run time: command_timeout, lockstep_timeout,
# idle_publish_period, standard_topics_every, clock_every; the rest is read-only.
sim_bridge:
  ros__parameters:
    # lockstep: one 1 ms step per state, with the first valid /joint_commands answering it
    # (its header stamp = the state's); realtime: 1 kHz wall clock
    step_mode: lockstep
    command_timeout: 0.02      # s, realtime: a command older than this (since the state it
                               # answers) is not applied: the safe hold torque instead
    # s of wall time, lockstep: after a controller has answered once, no valid answer to the
    # current state for this long = the controller is gone: the world then steps in real
    # time with the safe hold torque (safe and visible) until a valid answer comes, and
    # lock-step resumes with it. Before the first answer (and after a reset) it waits. A
    # live controller that is merely slow answers within milliseconds, even on a loaded
    # machine: 3 s never fires on it (test_wbc_graph: bit-identical runs under load).
    lockstep_timeout: 3.0
    # Safe hold (what ros2_control's hold-position does): when commands stop, joint PD to the
    # posture measured at that moment, plus gravity compensation from the simulated robot's
    # Pinocchio model, clipped to the URDF effort limits. Gains per joint: Kp = min(kp_max,
    # kp_cap m / dt^2), Kd = min(2 sqrt(Kp m), kd_cap m / dt), m = 1/(M^-1)_jj the effective
    # inertia (smaller of the seated and reach postures): stable at dt (FACTS.md).
    hold:
      kp_max: 300.0            # N m/rad
      kp_cap: 0.1
      kd_cap: 0.25
      gravity_compensation: true
    idle_publish_period: 0.1   # s (wall), lockstep: re-publish the state while waiting
    standard_topics_every: 10  # /joint_states, /base_state every n-th step (100 Hz)
    clock_every: 10            # /clock every n-th step (100 Hz; /robot_state: every step)
    frame_id: world
    start_paused: false        # true: no step until /sim_bridge/pause false (the bring-up
                               # starts a composed loop so, and releases it once all is up)
    scene:
      dt: 0.001                # s, physics step (1 kHz)
      gravity: -9.81           # m/s^2 along world z
      solver_iterations: 50
      clip_torque: true        # clip commands to the URDF effort limits (must be true)
      gui: false
      ground:
        friction: 1.0
        restitution: 0.0
        contact_stiffness: 0.0 # <= 0: PyBullet's rigid contact
        contact_damping: 0.0
      seat:
        enabled: true
        # m, seat surface height: the pelvis frame at base_position rests on it (pelvis
        # contour touching, no drop at the start) and, at the posture below, the thighs
        # touch its front edge and the soles lie flat on the ground: all five supports
        # closed at zero joint error (found by bisection on PyBullet's closest points; the
        # gaps are below 0.05 mm). Before (top 0.3155, hip -1.53, knee 1.20, ankle 0.33, the
        # pelvis 2 mm above the seat) the soles hung 16 mm above the ground and the thighs
        # 7.5 mm above the edge once seated: only a posture error put the feet down.
        top: 0.3175
        x_min: -0.25           # m, back edge
        x_max: 0.26            # m, front edge (the thighs rest on it: at most ~0.27)
        width: 0.45
        y: 0.0
        gap: 0.0
        friction: 1.0
        restitution: 0.0
        contact_stiffness: 0.0
        contact_damping: 0.0
      wall:
        enabled: true
        x: 0.63                # m, wall face (plane x = 0.63), in reach of the right hand
        thickness: 0.1
        width: 1.5
        height: 1.5
        y: 0.0
        friction: 1.0
        restitution: 0.0
        contact_stiffness: 0.0
        contact_damping: 0.0
      robot:
        base_position: [0.0, 0.0, 0.4708]   # pelvis link frame, resting on the seat
        base_rpy: [0.0, 0.0, 0.0]
        # rad, joints not named are 0 (primitive_wbc.robot.SEATED_POSTURE); legs: the
        # thighs on the seat's front edge, the soles flat (hip + knee + ankle pitch = 0)
        posture:
          left_hip_pitch_joint: -1.5013
          right_hip_pitch_joint: -1.5013
          left_knee_joint: 1.2721
          right_knee_joint: 1.2721
          left_ankle_pitch_joint: 0.2292
          right_ankle_pitch_joint: 0.2292
          waist_pitch_joint: 0.25
          left_shoulder_roll_joint: 0.1
          right_shoulder_roll_joint: -0.1
          left_elbow_joint: 0.3
          right_elbow_joint: 0.3
        surface:
          friction: 1.0
          restitution: 0.0
          contact_stiffness: 0.0
          contact_damping: 0.0
        # The hand's contact link (right_hand_contact, the r = 0.02 m fingertip sphere): G1's
        # hand is rubber. Hertz contact of a rubber sphere on a rigid plane (K. L. Johnson,
        # Contact Mechanics, 1985, ch. 4): F = 4/3 E* sqrt(R) d^1.5, E* = E / (1 - nu^2); with
        # natural rubber's E ~ 2 MPa, nu = 0.5, R = 0.02 m, the paper's 10 N indents it
        # d = 0.73 mm and the tangent stiffness there is 1.5 F / d = 2.0e4 N/m. Damping
        # 150 N s/m: damping ratio ~0.5 against the arm's ~1 kg effective mass at the hand
        # (rubber is lossy). contact_stiffness: 0.0 gives the rigid contact (measured too:
        # bench_wall_contact).
        fingertip:
          friction: 1.0
          restitution: 0.0
          contact_stiffness: 2.0e+4
          contact_damping: 150.0
        # Links that collide with the environment (["all"]: every link). G1's collision
        # meshes are dense (up to 19 k triangles): with every link colliding a step costs
        # ~1.8x as much (measured 630 vs 350 us on a loaded 2-core machine). In this scene
        # only the legs, the pelvis and the right arm can reach the seat, the ground or the
        # wall; the torso, head and left arm could only hit the ground after a fall.
        # m: collide with reduced convex hulls, at most this much inside the meshes'
        # hulls (a step costs ~0.55x; contacts and the seated state unchanged to 0.1 mm).
        # 0: the original meshes.
        hull_tolerance: 0.001
        collision_links:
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
          - right_shoulder_yaw_link
          - right_elbow_link
          - right_wrist_roll_link
          - right_wrist_pitch_link
          - right_wrist_yaw_link
          - right_hand_contact
      # Links whose contact wrench is measured and published (/contact_wrenches, one message per step).
      # The paper's contact set is "both feet and both hips". G1 sits on a flat seat on
      # three links: the pelvis (pelvis_contour_link, ~half the weight) and both thighs
      # (left/right_hip_yaw_link, on the seat's front edge). The seat contact ("hips") is
      # therefore the group {pelvis_contour_link, left_hip_yaw_link, right_hip_yaw_link};
      # all three are configured so that the configured contacts carry ALL the weight.
      # (A seat of two pads with a gap under the pelvis was tried: the pelvis sinks into the
      # gap, the hip pitch links land on the pads and the feet lift off the ground.)
      contact_links:
        - left_ankle_roll_link
        - right_ankle_roll_link
        - left_hip_yaw_link
        - right_hip_yaw_link
        - pelvis_contour_link
        - right_hand_contact
      extra_mass:               # kg added in the simulation only (model mismatch knob)
        torso_link: 0.0
