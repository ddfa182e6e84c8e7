# primitive_wbc_record (primitive_wbc/recorder_node.py): every topic of the run to a bag.
# Types, defaults, ranges: primitive_wbc/recorder_config.py SCHEMA; all start-up only.
recorder:
  ros__parameters:
    bag_dir: bags            # bags go to <bag_dir>/<bag_name>/
    bag_name: ""             # "" = run_<UTC date_time>
    include: ""              # regex (re.search on the topic name); "" = every topic
    exclude: ""              # regex of topics not to record; "" = none
    depth: 10000             # reader queue per topic, messages (10 s at 1 kHz)
    discovery_period: 0.1    # s between topic discoveries
    compression: zstd        # MCAP chunk compression: zstd (rosbag2's default), lz4, none
    preset: ""              # topic=pkg/msg/Type[@transient_local],... subscribed at start
    drain_quiet: 0.3         # s without messages before the bag closes after SIGINT
    drain_max: 5.0           # s at most of draining (for publishers that keep going)
    executor: events         # events (rclpy EventsExecutor) or single
    stamp_topics: /robot_state,/joint_states,/base_state  # recorded at their header stamp (sim_bridge's)
    stamp_max_ahead: 1.0     # s a header stamp may lead /clock to count as sim time
