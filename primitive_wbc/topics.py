"""Names, types and conventions of the graph's topics and services: the one place all nodes
(and the recorder, the tests, the bring-up) take them from.

Conventions
-----------
- Time: ``/clock`` comes from sim_bridge, one tick per 1 ms physics step; the recorder and
  primitive_server run on it (``use_sim_time``), so bag stamps and service events are sim
  time. torque_controller takes its time from the stamp of the ``/robot_state`` it
  answers, not from ``/clock`` (a ``/clock`` subscription costs its process a wake-up per
  step, ~0.1 ms of CPU on these 2 cores, on the lock-step loop's critical path); its
  commands and diagnostics carry sim-time stamps all the same.
- Joint order: always by name (``JointState.name``); never by index.
- q, v: Pinocchio's free-flyer convention. The base is the ``pelvis`` link frame (not its
  centre of mass). Quaternions are x, y, z, w.
- Contact wrenches (``primitive_wbc_interfaces/ContactWrenches``, all contact links in one
  message): per link, the total wrench the environment exerts on it, N and N m, about the
  origin of the link's frame and expressed in that frame (the convention of a
  ``WrenchStamped`` whose ``header.frame_id`` is the link); and the part of it that the
  wall exerts (``plate_wrenches``: the wall is instrumented like a force plate,
  ``force_plate``), so the hand's wall contact is told from what it meets on its way.
- Rates: per 1 ms step sim_bridge publishes ``/clock`` and ``/robot_state`` (everything a
  controller reads: joints, base, contact wrenches, one message), and every
  ``standard_topics_every`` steps (10: 100 Hz) the standard ``/joint_states`` and
  ``/base_state`` for ROS tools. On 2 cores every 1 kHz message costs each subscriber a
  wake-up, ~50-80 us of CPU per step: the 1 kHz loop reads one message, not one per part.

Pure Python: no rclpy import.
"""

CLOCK = "/clock"  # rosgraph_msgs/msg/Clock
#: position rad, velocity rad/s, effort = torque actually applied in the last step, N m.
JOINT_STATES = "/joint_states"  # sensor_msgs/msg/JointState
#: pelvis frame pose in ``world``; twist in ``pelvis`` (child) frame = Pinocchio's v[:6].
BASE_STATE = "/base_state"  # nav_msgs/msg/Odometry
#: the whole measured state of one step: joint state, base odometry, contact wrenches
#: (the three messages above, nested, same stamp), every step.
ROBOT_STATE = "/robot_state"  # primitive_wbc_interfaces/msg/RobotState
#: joint torque command by name: JointState with ``effort`` in N m (position/velocity empty).
#: Its header stamp names the /robot_state it answers: in lock-step mode the world steps once
#: per state, with the first valid command answering it (see sim_bridge_pkg.sim_bridge_node).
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
