"""Test session set-up: every ROS node test runs on its own DDS domain, this machine only.

The pytest process takes the environment of :func:`primitive_wbc.ros_env.isolated_ros_env`
(loopback-only Fast DDS profile, unless ``PRIMITIVE_WBC_NETWORK=hosts``) before any test
imports rclpy, so its own nodes and the processes it starts share it.
"""

from primitive_wbc.ros_env import claim_domain, use_isolated_ros_env

# a domain no other test run or graph on this machine holds (file lock, see claim_domain)
use_isolated_ros_env(claim_domain())
