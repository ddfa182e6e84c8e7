# Lock-step bookkeeping of sim_bridge for one state: which command the step that led to it
# applied, and what the bridge ignored. The "steps" are 1 ms physics steps.
#
# Pairing: a /joint_commands message answers the state whose stamp its header carries. The
# step from state k (stamp k dt) to state k + 1 applies the first valid command answering
# state k (lock-step: the world waits for it) or, in real-time mode, the newest valid command
# answering a state <= k that is at most sim_bridge's max_command_age old.

# Header stamp of the command applied in the step that ended at this state: the stamp of the
# state its torque was computed from. Zero when no command was applied.
builtin_interfaces/Time command_stamp

# Steps between the state the applied torque was computed from and the step it was applied
# in: 0 in lock-step; -1 when no command was applied (the bridge's safe hold torque).
int32 delay_steps

# Since sim_bridge started: commands received that stepped nothing (they answered a state
# other than the current one: late, duplicate, from a stray publisher; or were invalid) ...
uint64 ignored_commands
# ... and, of those, the invalid ones (malformed, unknown joints, non-finite effort).
uint64 rejected_commands
