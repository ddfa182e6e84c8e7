# The demo's paper_conditions run (issue 11; primitive_wbc/paper_conditions.py): the paper's
# controller (mode paper, Eqs. 29-44, equality constraints only, closed form) under the
# conditions of its Table 1 as far as they are known, beside the demo's runs under our own
# conditions ("same conditions as ours"). Overrides are dotted parameter names of each node's
# schema, checked when loaded. Measured in-process: bench/bench_paper_conditions.py.
paper_conditions:
  # m the touch reference's sphere centre ends past the wall plane (ours: 0.01). The paper's
  # force stays near its desired 10 (10.7): its reference pushes little into the wall. Ours
  # adds the Eq. 34 joint PD's push, ~1.3 N per mm of reference inside the wall at the hand
  # (demo, low target: 22.6 N at 10 mm, 10.96 N at 1 mm; at 0 mm the hand stops short of the
  # wall, no contact). At 1 mm the rubber tip is 0.5 mm in: a pelvis that re-seated 3.6 mrad
  # pitched back moved the hand 1.1 mm back and off the wall (the high run's stalled plan of
  # an earlier session, README "Clearance"); this session's demo: 10.5 / 10.3 N, low / high.
  # In-process (primitive_wbc.planned_touch, clearance on, statistics from the onset), error /
  # sigma low, high: 1 mm 5.3 / 7.2 %, 3.1 / 7.6 %; 1.5 mm 13.5 / 7.1 %, 9.9 / 7.3 % (both
  # errors within 2x of the paper's, the low one at its edge); 2 mm 21.7 / 7.1 %, 16.8 / 7.3 %.
  # Kept at 1 mm: the depth is a condition, not a fit to the paper's figures.
  press_depth: 0.001
  # the request carries the wall's normal: the server's guarded approach (3 cm/s). Without
  # it (a plain final-frame goal) the paper-mode hand stopped 4 mm short of the wall at
  # depths of 1, 5 and 10 mm alike (no contact): kept.
  guarded_approach: true
  # Table 1's statistics are "during reaching", the first-contact spike the paper names as
  # its limitation included: from the onset (ours: from 0.5 s after it).
  window:
    settle_s: 0.0
  # s the run goes on after the motion (the demo's --hold: 3): at 1 mm the hand meets the
  # wall in the creep's last 0.15 s (demo, both targets: onset 8.46 s), the statistics take
  # the 5.15 s from there (an earlier session's plans met it 2.2 s after the motion's end)
  hold_s: 5.0
  description: >-
    The paper's QP (mode paper; the hand's force pinned to s F_d while it touches,
    hand.paper_pinned, the default: with Eq. 29's w_F(d) on the hand the QP leans on the wall
    and makes no lasting touch), the touch reference ending 1 mm past the wall (ours: 10 mm),
    the statistics from the touch onset (the paper's first-contact spike included). The rubber
    fingertip is kept: the paper states no contact model (rigid tip at 1 mm, low target, hold
    statistics: error 16.5 %, peak 1.28x; rubber 9.6 %, 1.02x). The mean error comes near
    the paper's (demo: low 5.4 % against its 7 %, within a factor of 2; high 2.9 %, under
    half its 12 %: the force stays nearer 10 N; an earlier demo 11.9 / 5.6 %); its sigma of
    141 % does not: a lasting contact under this controller swings by 1-2 N (sigma 7-17 %
    from the onset, demo 6.8 / 7.4 %; 2-4 % over the hold). A sigma of 14 N at a mean of
    10.7 N in a unilateral contact needs the hand to leave and hit the wall again and again,
    or a spike of ~1070 N^2 s over the 5.4 s from the onset (e.g. 460 N for 5 ms); no condition
    tried gave either with a lasting contact (bench/bench_paper_conditions.py: sigma at most
    57 %, those above 20 % with mean errors of 60-130 %; the rigid tip with a 0.3 m/s approach:
    error 11.0 %, sigma 13.7 %, peak 1.20x).
  overrides:
    torque_controller:
      mode: paper
