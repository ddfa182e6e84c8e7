# Desired vs measured wrench at one contact, world-aligned axes about the contact frame's origin
# (N, N m).
string name
bool active
geometry_msgs/Wrench desired
geometry_msgs/Wrench measured
geometry_msgs/Wrench commanded
