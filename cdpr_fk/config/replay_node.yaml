# Parameters of replay_node (node name cdpr_replay).
#   ros2 run cdpr_fk replay_node --ros-args --params-file replay_node.yaml -p bag:=/path/bag_dir
# Every value below is the default. Units are SI (s).
/**:
  ros__parameters:
    # The bag, what `ros2 bag play` takes: a bag directory with metadata.yaml
    # (split files, mcap or sqlite3 storage, any rosbag2 version), a single .mcap
    # (chunks compressed or not) or a single .db3 file; cdr messages. Required.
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
