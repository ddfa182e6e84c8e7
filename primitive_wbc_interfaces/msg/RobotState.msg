# The robot's whole measured state at one instant: what a 1 kHz controller reads per step.
#
# sim_bridge publishes one per physics step (/robot_state); the same content at a lower rate
# goes out as standard topics for ROS tools (/joint_states, /base_state). One message, not
# three: at 1 kHz on two cores every message costs every subscriber a wake-up per step.
# All four headers carry the same stamp (the sim time of the state).
std_msgs/Header header
# position rad, velocity rad/s, effort = the torque applied in the last step, N m; by name
sensor_msgs/JointState joint_state
# pelvis frame pose in the world frame; twist in the pelvis (child) frame, m/s and rad/s
nav_msgs/Odometry base
# every contact link's wrench, link frame, about the link origin (N, N m)
ContactWrenches contacts
# the command applied in the step that led to this state (lock-step pairing, staleness)
LoopStatus loop
