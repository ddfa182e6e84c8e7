# primitive_server: motion primitives (left-to-right HMMs), recognition and goal-conditioned
# synthesis (Takano & Nakamura 2017, Eq. 27). ROS 2 parameter file; nested keys are dotted
# parameter names (synthesis.w_g). Angles rad, lengths m, times s. Types, defaults, ranges
# and read-only: motion_primitive_pkg/server_config.py SCHEMA (this file agrees with it);
# numbers are checked at start-up and on `ros2 param set` (finite, in range); library,
# random_seed, ik.base_*, introspection and start_from_current are start-up only.
primitive_server:
  ros__parameters:
    library: ""                # primitive library file; "" = the embedded default library
    synthesis:
      # how a request without its own w_g / w_d gets them: "precision" (w_g from the
      # primitive's precision for the goal_pull at the goal frame, a deformation term that
      # spreads the goal over `spread` s, w_d as below), "paper" (w_g = w_d = 100) or
      # "fixed" (w_g, w_d as below); synthesis.py Weights
      weights: precision
      goal_pull: 0.999         # fraction of the way to a goal at its frame (precision)
      spread: 0.2              # s, how far before a goal frame the motion bends (precision)
      w_g: 1.0e+7              # rad^-2, goal weight of "fixed"
      w_d: 1.0e+6              # rad^-2, jerk weight (third differences per frame)
      max_iterations: 50       # EM iterations at most
      rtol: 1.0e-3             # stop when Psi gains less than rtol * |Psi| in an iteration
      max_duration: 30.0       # s, longest motion a request may ask for
      goal_tolerance: 0.01     # rad, largest goal error after synthesis (else success: false)
      still_joint_tolerance: 1.0e-4  # rad: joints the motion moves less are left out (held)
      max_goals: 100           # most goals in one Synthesize request
      random_seed: 0           # seed of init "random"
    recognition:
      max_samples: 10000       # most trajectory points (and resampled frames) of a Recognize
    ik:
      tolerance: 0.02          # m, largest miss of a "touch here" goal (IK and result)
      # pelvis in the world (seated scene) until /base_state gives the measured one, m
      base_position: [0.0, 0.0, 0.4708]
      base_quaternion: [0.0, 0.0, 0.0, 1.0]  # x, y, z, w
    approach:                  # guarded approach of a touch goal with a surface normal
      distance: 0.03           # m, pre-contact stand-off along the normal
      # m/s along the normal: a person's brisk touch; the first contact stays bounded by the
      # rubber fingertip (sim_bridge scene.robot.fingertip) and the controller's contact switch
      speed: 0.03
      ramp: 0.3                # s, smooth start and stop of the creep
      settle: 1.0              # s at rest at the pre-contact posture before the creep
      # until the creep the link stays behind the stand-off plane (through the pre-contact
      # point, normal to the surface): frames inside it are pulled back by posture goals
      clearance_tolerance: 0.002  # m a frame may be inside the plane
      clearance_margin: 0.01      # m behind the plane a pulled-back frame is put
      clearance_passes: 0         # extra syntheses at most (0: off; see the README)
    # both arms keep clear of the seat, the wall and the body (convex hulls of G1's collision
    # meshes, motion_primitive_pkg/clearance.py): a clearance term in the Eq. 27 iteration,
    # the transfer and the approach corrected likewise; the touching hand and the wall only
    # in the last touch_frames of the motion and the approach are left out
    # (on by default: a touch request then costs ~10-20 s of CPU, well under 1 s off; the
    # demo's plans keep 2.0 cm: results/primitives.json "clearance")
    clearance:
      enabled: true
      margin: 0.02             # m, least distance of an arm link from seat, wall, body
      weight: 1.0e+9           # m^-2, w_c of -(w_c / 2) sum max(0, margin - d)^2
      tolerance: 0.005         # m a plan may fall short of the margin (tests, report)
      touch_frames: 25         # last frames of a guarded touch without hand-wall pairs
      # m, x_min, x_max, y_min, y_max, z_min, z_max (config/sim_bridge.yaml scene.seat / wall)
      seat_box: [-0.25, 0.26, -0.225, 0.225, 0.0, 0.3175]
      wall_box: [0.63, 0.73, -0.75, 0.75, 0.0, 1.5]
    # motions start at rest at the current posture (/joint_states): a minimum-jerk transfer
    # from it to the synthesized motion's first frame (at rest), then the motion
    start_from_current: true
    transfer:
      max_speed: 1.5           # rad/s, peak joint speed of the transfer
      min_duration: 0.3        # s
      # rad/s^2: a transfer bent by the clearance correction is re-timed (its postures kept)
      # until it keeps max_speed and this (what the plain one reaches at its shortest)
      max_acceleration: 15.0
    # s of wall time an executed request waits for a first /joint_states; then it is refused
    # (a motion planned from the primitive's own start begins far from the robot)
    current_state_timeout: 10.0
    # s of sim time: a published /reference_trajectory is stamped with its start, the newest
    # /clock at publication + this lead (before any /clock: zero, the controller's next
    # tick), so a restarted controller never replays one that ended
    trajectory_lead: 1.0
    introspection: true        # service events (CONTENTS) for the recorder
