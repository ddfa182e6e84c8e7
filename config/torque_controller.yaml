# Whole-body torque controller (wbc_controller_pkg): one control step per 1 ms of sim time.
# Units: SI (N, N m, rad, s). Wrenches are the ones the environment exerts on the robot, world
# axes, about the contact point (the link origin plus `offset`, m, in the link frame).
# Types, defaults, ranges, read-only: wbc_controller_pkg/config.py SCHEMA (this file agrees
# with it). Applied at run time (ros2 param set): mode, diagnostics_period, gains.*,
# contacts.<link>.force / .torque; everything else is read-only (the QP is built once).
torque_controller:
  ros__parameters:
    # paper: Eqs. 29-44 exactly | consistent: + unilateral, friction, CoP, torque limits,
    # contact-consistent accelerations, closed force loop | pd: the Eq. 45 baseline
    mode: consistent
    dt: 0.001  # control period, s
    # s of sim time between diagnostics (20 Hz: one costs ~0.2 ms to build and send)
    diagnostics_period: 0.05
    # Eq. 34 gains on the reference, acceleration level: Kp 1/s^2, Kd 1/s
    gains:
      joint_kp: 400.0
      joint_kd: 40.0
      base_kp: 100.0
      base_kd: 20.0
    # Eq. 45 baseline: torque-level gains Kp = m w^2, Kd = 2 zeta m w from the joint's
    # effective inertia m = 1/(M^-1)_jj (smaller of the seated and reach postures), capped by
    # Kp <= kp_cap * m / dt^2 and Kd <= kd_cap * m / dt (FACTS.md).
    pd:
      kp_max: 300.0  # N m/rad
      kd_max: 10.0  # N m s/rad
      kp_cap: 0.25
      kd_cap: 0.5
      gravity_compensation: false  # Eq. 45 has none
    # Cost weights of Eq. 29 (w_F(d) = 10 is the paper's; w_F, w_tau were lost: ours)
    weights:
      desired_force: 10.0  # w_F(d), per N^2
      other_force: 1.0  # w_F
      torque: 0.001  # w_tau, per (N m)^2
      hand_force: 1000.0  # consistent: weight of the (closed-loop) hand force target
      inactive_force: 1.0e+6  # paper: pins a contact that is not touching to zero
      # |F|^2 of a 6-D wrench mixes N and N m: its moment counts as (moment / length)^2, so
      # a foot moment costs what the force that makes it at the sole's edge costs
      moment_length: 0.05  # m
      base_slack: 1.0e+7  # consistent: per (m/s^2)^2 of base acceleration the QP may give up
      # Both QP modes: per N^2 of the supports' tangential forces (feet, thighs, pelvis; their
      # desired value is zero). The paper's quarter-weight split cannot be balanced by normal
      # forces here (G1's CoM is 0.13 m ahead of the pelvis, the ankles 0.40 m: normal forces
      # put at most 37 % of the weight on the feet and 50 % on feet and thighs together), and
      # with w_F(d) alone the QP came closer by friction couples (feet pulled back 27 N, the
      # pelvis pushed forward 46 N): internal forces of the closed seat-leg-ground chain
      # (21 support wrench components, J_c^T of rank 18), which no torque sets; the simulator
      # loaded the feet with 6 N instead of 32, the ankle torques tipped them onto their heels
      # and the posture drifted 0.06 (consistent) / 0.34 rad (paper) in 1 s. With this weight
      # the QP keeps to the split the statics allow (QP: feet 24 N each, thighs 51, pelvis
      # 178; tangential <= 3.2 N) and the posture holds to 5e-4 rad over 10 s in both modes
      # (bench_wall_contact). 1000 held as well, but pulled the paper QP's pinned hand to
      # 0.05 N. 0: the weights of Eq. 29 alone.
      support_tangential: 100.0
    qp:
      eps_abs: 1.0e-7  # N, N m: residual of the equalities (the EoM)
      eps_primal_inf: 1.0e-8  # ProxSuite's 1e-4 default reports feasible QPs infeasible
      max_iter: 100  # outer and inner iterations (a failing solve must stay cheap)
      # consistent: proximal parameters each warm-started solve starts from. ProxSuite keeps
      # the last solve's mu; after one of its internal resets (mu -> 0.91) every later
      # warm-started solve took 60-90 iterations (~1 ms) through the whole wall contact.
      # Restarting at these: 2 iterations, the solution unchanged to 1e-7.
      warm_mu_eq: 1.0e-5
      warm_mu_in: 1.0e-4
      # consistent: first re-solve the last solution's active set (one KKT solve) and keep
      # it only if it meets the QP's optimality conditions to eps_abs; ProxSuite otherwise
      # (false: ProxSuite every tick, the same optimum at ~1.4x the tick cost).
      active_set_step: true
      # paper: solve the QP of Eqs. 29-44 (diagonal cost, the 35 EoM rows as its only
      # constraints) in closed form: one 35 x 35 Cholesky solve of its KKT conditions, checked
      # against eps_abs (N, N m) on the EoM; singular -> the fallback, as a failed solve.
      # false: ProxSuite's iterations (the same optimum to ~1e-7 N, N m, 2-5x the solve's cost).
      paper_closed_form: true
    # A tick whose solve fails reuses the last solved torque for the first reuse_ticks failed
    # ticks in a row, then applies the fallback torque: gravity compensation plus the Eq. 45
    # joint PD (pd: gains) to the posture measured at the first failed tick, so the robot
    # stays where it is; every tick solves again (a failed solver restarts cold). After
    # reanchor_ticks failed ticks in a row the reference is re-anchored at the measured state:
    # the joints brake from their measured rates to rest, the base holds its measured pose
    # (the motion is dropped, with a log line).
    safe:
      reuse_ticks: 2  # failed ticks that reuse the last solved torque (1-2 ms old)
      reanchor_ticks: 5  # consecutive failed ticks before the reference is re-anchored
      brake_acceleration: 30.0  # rad/s^2, about the largest deceleration of the braking
    # Contacts: feet are 6-D wrenches with a centre-of-pressure rectangle (sole plane
    # z = sole_z in the foot link); the others are 3-D point forces at `offset`.
    contacts:
      # The paper's "both feet and both hips": the seat is met by the pelvis and both thighs
      # (config/sim_bridge.yaml); the thighs carry the hips' desired quarter-weights, the
      # pelvis is in F-bar (no desired wrench, pulled towards zero by w_F).
      names: [left_ankle_roll_link, right_ankle_roll_link, left_hip_yaw_link, right_hip_yaw_link,
        pelvis_contour_link, right_hand_contact]
      hand: right_hand_contact
      mu: 0.7  # friction coefficient used by the QP (the sim has 1.0)
      # desired vertical force of each support = share * m g (the paper's quarter; not
      # reachable in this scene's statics: see weights.support_tangential)
      support_weight_share: 0.25
      consistency_kv: 20.0  # 1/s, contact-point velocity damping in the consistent projection
      # consistent: also project a_d onto the supports' contact constraints. Off: seat and feet
      # over-constrain base and legs, the projection then removes their posture feedback,
      # and the seated robot tipped over within 1 s in closed loop. The hand is always
      # projected while it touches.
      project_supports: false
      left_ankle_roll_link:
        kind: foot
        offset: [0.0, 0.0, 0.0]
        normal: [0.0, 0.0, 1.0]
        desired: true
        force: [0.0, 0.0, 0.0]  # z replaced by support_weight_share * m g
        torque: [0.0, 0.0, 0.0]
        sole_z: -0.035
        sole_x: [-0.02, 0.09]  # the sole spans [-0.05, 0.12] x [-0.03, 0.03]: kept inside
        sole_y: [-0.015, 0.015]
      right_ankle_roll_link:
        kind: foot
        offset: [0.0, 0.0, 0.0]
        normal: [0.0, 0.0, 1.0]
        desired: true
        force: [0.0, 0.0, 0.0]
        torque: [0.0, 0.0, 0.0]
        sole_z: -0.035
        sole_x: [-0.02, 0.09]  # the sole spans [-0.05, 0.12] x [-0.03, 0.03]: kept inside
        sole_y: [-0.015, 0.015]
      # thigh on the seat's front edge: the contact point PyBullet reports at the seated
      # posture (config/sim_bridge.yaml), in the link frame
      left_hip_yaw_link:
        kind: point
        offset: [-0.0974, -0.0109, -0.0984]
        normal: [0.0, 0.0, 1.0]
        desired: true
        force: [0.0, 0.0, 0.0]
        torque: [0.0, 0.0, 0.0]
      right_hip_yaw_link:
        kind: point
        offset: [-0.0974, 0.0109, -0.0984]
        normal: [0.0, 0.0, 1.0]
        desired: true
        force: [0.0, 0.0, 0.0]
        torque: [0.0, 0.0, 0.0]
      pelvis_contour_link:
        kind: point
        offset: [0.003, 0.0, -0.153]  # under the pelvis, on the seat
        normal: [0.0, 0.0, 1.0]
        desired: false
        force: [0.0, 0.0, 0.0]
        torque: [0.0, 0.0, 0.0]
      # The hand: the wall pushes back along -x; the hand pushes the wall with 10 N along +x
      # (the paper's (10, 0, 0), in N).
      right_hand_contact:
        kind: point
        offset: [0.0, 0.0, 0.0]
        normal: [-1.0, 0.0, 0.0]
        desired: true
        force: [-10.0, 0.0, 0.0]
        torque: [0.0, 0.0, 0.0]
    # Hand contact detection on the measured normal force, with hysteresis, and the blend
    # that brings the contact into the QP without a torque jump.
    hand:
      on_threshold: 0.5  # N
      off_threshold: 0.1  # N
      off_ticks: 30  # ticks below off_threshold before the contact is dropped
      # s, desired force ramp (smoothstep) after contact: short, so that the force holds
      # within 2 % in < 0.3 s of the touch (0.1 s: 0.23 s at 3 cm/s, peak 1.05x, rubber tip)
      ramp_time: 0.1
      force_max: 40.0  # N, upper bound of the hand's normal force in the QP
      # paper: while the hand touches, the QP's hand force is pinned to s F_d (the ramped
      # desired force) by weights.inactive_force, as it is pinned to zero before the touch:
      # the wall is taken as giving the desired force, the other contacts balance the base.
      # false: the hand weighs w_F(d) = 10 like the feet and hips (Eq. 29 as printed); the
      # QP then uses the hand, the longest lever on the base, to balance the base rows and
      # asks the wall for what a unilateral, frictional contact cannot give (measured on the
      # scripted reach, rubber tip: -37 N along the wall and a +11 N pull at the end of the
      # ramp, the hand slips off, up to 336 N asked of it in the air, the robot thrown off
      # the seat; bench/bench_paper_conditions.py).
      paper_pinned: true
    # Closed force loop (consistent): integral of the measured hand force error, bounded.
    force_loop:
      enabled: true
      ki: 30.0  # 1/s: F_cmd = F_d + xi, d xi/dt = ki (F_d - F_measured)
      limit: 8.0  # N, |xi| per axis (anti-windup clamp)
    # /reference_trajectory (JointTrajectory, latched): checked before it is stored; a refused
    # one is logged with the field at fault and the previous reference is kept. Its header
    # stamp is its start, s of sim time (primitive_server: its /clock at publication +
    # trajectory_lead; zero: the next tick).
    trajectory:
      max_points: 20000  # more are refused from the count alone, before any conversion
      limit_tolerance: 0.02  # rad a point's position may lie beyond the URDF joint limits
      # A trajectory that ended before the state being answered is never replayed (the topic
      # is latched: a restarted controller receives the last one): the controller holds.
      # One already under way is joined only if every joint it names is within this of its
      # reference at that time, else the controller holds (logged).
      max_join_error: 0.1  # rad
