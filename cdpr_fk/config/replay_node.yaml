# Parameters of replay_node (node name cdpr_replay).
#   ros2 run cdpr_fk replay_node --ros-args --params-file replay_node.yaml -p bag:=/path/run.mcap
# Every value below is the default. Units are SI (s).
/**:
  ros__parameters:
    # Path of the recording: a single-file ROS 2 MCAP with cdr messages. Required.
    bag: ""

    # Playback speed factor (dimensionless). 1.0 = recorded speed (log times
    # divided by rate); 0 = as fast as the subscribers take the messages.
    rate: 1.0

    # Start again from the first message after the last one (bool). If false the
    # node exits 0 after the last message. Default false.
    loop: false

    # Recorded topics to replay (list of names). Empty = all topics in the file.
    topics: []

    # Publish /clock (rosgraph_msgs/Clock) from the recording's log times (bool). Default true.
    clock: true

    # Before the first message wait up to this long until every replayed topic
    # has a subscriber (s). Default 5.0.
    wait_for_subscribers: 5.0
