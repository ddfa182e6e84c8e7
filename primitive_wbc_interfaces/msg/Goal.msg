# One goal of a synthesis request: the z_g and Delta_g of the paper's Eq. 27.
# Give either a goal posture on a subset of joints (joint_names + positions, rad),
# or a point in the world for a link of the robot ("touch here": link + point, m),
# which the server turns into a goal posture by inverse kinematics.

# Frame index of the goal in the synthesized motion; -1 is the last frame.
int32 frame -1

# Goal posture on a subset of the primitive's joints, rad.
string[] joint_names
float64[] positions

# Task-space goal: a link (e.g. right_hand_contact) to place at point, world frame, m.
string link
geometry_msgs/Point point

# Optional, with link/point at the last frame: the outward normal of the surface to touch
# (world frame; zero = none). With it the motion is a guarded approach: the primitive's
# motion ends the server's approach distance out along the normal, then the link creeps in
# along -normal to point at the server's approach speed, so it meets the surface slowly.
geometry_msgs/Vector3 normal
