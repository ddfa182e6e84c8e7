# Measured contact wrenches of all contact links at one instant (sim_bridge, every step).
#
# wrenches[i] is the total wrench the environment exerts on link names[i]: force N, torque
# N m, about the origin of that link's frame and expressed in that frame (the convention of a
# geometry_msgs/WrenchStamped with header.frame_id = names[i]). A link out of contact has a
# zero wrench. One message for all links: at 1 kHz a message per link costs every
# subscriber a wake-up per link.
std_msgs/Header header
string[] names
geometry_msgs/Wrench[] wrenches
# One object of the scene is instrumented like a force plate (sim_bridge: the wall), named
# force_plate; plate_wrenches[i] is the part of wrenches[i] that this object exerts on
# link names[i] (same reference point and frame). wrenches[i] - plate_wrenches[i] is what
# the link meets elsewhere (the seat, the ground). Both empty: no instrumented object.
string force_plate
geometry_msgs/Wrench[] plate_wrenches
