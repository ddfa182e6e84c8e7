# Diagnostics of the whole-body torque controller, published at a reduced rate.
std_msgs/Header header

# paper | consistent | pd
string mode

# Control ticks run and QP solves that fell back to the safe torque.
uint64 ticks
uint64 fallbacks

# ProxSuite status of the last solve (0 = solved); -1 when no QP ran (pd mode).
int32 qp_status

# Cost of the last tick and the median/p99 over the reporting window, microseconds.
float64 tick_us
float64 tick_us_median
float64 tick_us_p99
float64 solve_us

# RMS and max joint tracking error of the last tick, rad.
float64 tracking_error_rms_rad
float64 tracking_error_max_rad

# Reference trajectory progress, s (negative: holding the initial posture).
float64 trajectory_time_s

# Lock-step integrity, from sim_bridge's LoopStatus of the states answered: the delay in steps
# between the state a torque was computed from and the step it was applied in, for the last
# state and the largest since start (0 in lock-step; -1: the bridge applied its safe torque);
# the bridge's counts of commands ignored (they stepped nothing) and rejected (invalid).
int32 command_delay_steps
int32 command_delay_steps_max
uint64 ignored_commands
uint64 rejected_commands
# States received and not answered: a stamp answered already (the bridge re-publishing
# while it waits), or older than the last one without a reset.
uint64 states_not_answered

# QP failures recovered from (a streak of fallbacks that ended), the longest streak (ticks),
# and references re-anchored at the measured posture after a failure.
uint64 recoveries
uint32 fallback_streak_max
uint64 reanchors

ContactDiagnostics[] contacts
