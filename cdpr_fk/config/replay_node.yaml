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

    # Publish /clock (rosgraph_msgs/Clock), as rosbag2's --clock (bool). Default false.
    # true: at clock_rate Hz of wall time, the playback time (first log time +
    # elapsed wall time x rate; with rate 0 the log time of the message going out),
    # through gaps between messages too. A recorded /clock topic is never replayed.
    clock: false

    # Rate of /clock with clock: true (Hz, > 0). Default 40.0 (rosbag2's).
    clock_rate: 40.0

    # Before the first message wait up to this long (s; 0 = do not wait) until
    #  - every replayed topic listed in wait_for_topics has a subscriber, and
    #  - every subscriber the ROS graph shows on a replayed topic is matched;
    # with neither (nothing listed in the bag, nobody subscribed), until a first
    # subscriber on any replayed topic. Topics nobody subscribes to (e.g. the
    # ground truth without compare_node) are not waited for. Default 5.0.
    wait_for_subscribers: 5.0

    # Replayed topics that must have a subscriber before the first message (list of
    # names; names the bag does not hold are ignored). Default: fk_node's encoder
    # input as the recordings name it.
    wait_for_topics: [/cdpr/joint_states]
