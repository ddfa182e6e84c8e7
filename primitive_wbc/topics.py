"""Names, types and conventions of the graph's topics and services: the one place all nodes
(and the recorder, the tests, the bring-up) take them from.

Conventions
-----------
- Time: every node runs on sim time (``use_sim_time``); ``/clock`` comes from sim_bridge,
  one tick per 1 ms physics step.
- Joint order: always by name (``JointState.name``); never by index.
- q, v: Pinocchio's free-flyer convention. The base is the ``pelvis`` link frame (not its
  centre of mass). Quaternions are x, y, z, w.
- Contact wrenches (``WrenchStamped``): the total wrench the environment exerts on the
  contact link, N and N m, about the origin of the link frame named in
  ``header.frame_id`` and expressed in that frame (the ROS convention).

Pure Python: no rclpy import.
"""

CLOCK = "/clock"  # rosgraph_msgs/msg/Clock
#: position rad, velocity rad/s, effort = torque actually applied in the last step, N m.
JOINT_STATES = "/joint_states"  # sensor_msgs/msg/JointState
#: pelvis frame pose in ``world``; twist in ``pelvis`` (child) frame = Pinocchio's v[:6].
BASE_STATE = "/base_state"  # nav_msgs/msg/Odometry
#: one topic per contact link: CONTACT_WRENCH_PREFIX + link name.
CONTACT_WRENCH_PREFIX = "/contact_wrench/"  # geometry_msgs/msg/WrenchStamped
#: joint torque command by name: JointState with ``effort`` in N m (position/velocity empty).
#: In lock-step mode each command received advances the world by one 1 ms step.
JOINT_COMMAND = "/joint_commands"  # sensor_msgs/msg/JointState
ROBOT_DESCRIPTION = "/robot_description"  # std_msgs/msg/String, transient local
#: the trajectory the controller tracks (transient local: latched for late joiners).
REFERENCE_TRAJECTORY = "/reference_trajectory"  # trajectory_msgs/msg/JointTrajectory
CONTROLLER_DIAGNOSTICS = "/torque_controller/diagnostics"  # ControllerDiagnostics

SIM_RESET = "/sim_bridge/reset"  # std_srvs/srv/Trigger
SIM_PAUSE = "/sim_bridge/pause"  # std_srvs/srv/SetBool (true = pause)

SYNTHESIZE = "/primitive_server/synthesize"  # primitive_wbc_interfaces/srv/Synthesize
RECOGNIZE = "/primitive_server/recognize"  # primitive_wbc_interfaces/srv/Recognize
LIST_PRIMITIVES = "/primitive_server/list_primitives"  # primitive_wbc_interfaces/srv/ListPrimitives


def contact_wrench_topic(link: str) -> str:
    """Topic of the measured wrench on ``link``."""
    return CONTACT_WRENCH_PREFIX + link
