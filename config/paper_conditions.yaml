# The demo's paper_conditions run (issue 11; primitive_wbc/paper_conditions.py): the paper's
# controller under the conditions of its Table 1 as far as they are known, beside the runs
# under our own conditions. Overrides are dotted parameter names of each node's schema.
paper_conditions:
  press_depth: 0.0
  description: >-
    draft
  overrides:
    torque_controller:
      mode: paper
