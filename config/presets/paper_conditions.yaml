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
  # wall, no contact).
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
  # wall only as the joint PD closes its last millimetre, 2.2 s after the motion ended at the
  # high target (with 3 s it kept 0.76 s of contact for the statistics)
  hold_s: 5.0
  description: >-
    The paper's QP (mode paper; the hand's force pinned to s F_d while it touches,
    hand.paper_pinned, the default: with Eq. 29's w_F(d) on the hand the QP leans on the wall
    and makes no lasting touch), the touch reference ending 1 mm past the wall (ours: 10 mm),
    the statistics from the touch onset (the paper's first-contact spike included). The rubber
    fingertip is kept: the paper states no contact model (rigid tip at 1 mm, low target, hold
    statistics: error 16.5 %, peak 1.28x; rubber 9.6 %, 1.02x). The mean error comes within
    the paper's range (demo: low 11.9 % against its 7 %; high 5.6 %, just under half its 12 %); its
    sigma of 141 % does not: a lasting contact under this controller swings by
    1-2 N (sigma 10-17 % from the onset, 2-4 % over the hold). A sigma of 14 N at a mean of
    10.7 N in a unilateral contact needs the hand to leave and hit the wall again and again,
    or a spike of ~1070 N^2 s over the 5.4 s from the onset (e.g. 460 N for 5 ms); no condition
    tried gave either with a lasting contact (bench/bench_paper_conditions.py: sigma at most
    57 %, those above 20 % with mean errors of 60-130 %; the rigid tip with a 0.3 m/s approach:
    error 11.0 %, sigma 13.7 %, peak 1.20x).
  overrides:
    torque_controller:
      mode: paper
