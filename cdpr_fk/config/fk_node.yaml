# Parameters of fk_node (node name cdpr_fk), usually run in namespace /cdpr:
#   ros2 run cdpr_fk fk_node --ros-args -r __ns:=/cdpr --params-file fk_node.yaml
# Every value below is the default. Units are SI (m, rad, N, s).
/**:
  ros__parameters:
    # Path of the robot description YAML (see INTERFACE.md). Empty string or
    # unset = the packaged CRAFT-like 4-cable robot (cdpr_fk/robots/craft_like_4c.yaml).
    # A bad file stops the node with one error line naming the file and key.
    robot_description: ""

    # Forward-kinematics solver: "ufknn" (unsupervised FK neural network,
    # warm-started per message), "newton" (damped Newton on the kinetostatic
    # equations) or "lsq" (scipy least squares).
    solver: ufknn

    # UFKNN settings. mu also weights the loss of newton/lsq; the other keys
    # apply to the ufknn solver only.
    ufknn:
      # Hidden-layer width of the network (count). Default 160.
      hidden_nodes: 160
      # Training optimizer: "lm" (Levenberg-Marquardt) or "sgd". Default lm.
      optimizer: lm
      # Learning rate of the sgd optimizer (dimensionless). Default 1.0e-4.
      learning_rate: 1.0e-4
      # Weight mu of the wrench residuals in the loss (eq. 10, dimensionless). Default 50.0.
      mu: 50.0
      # Training stops when the loss (eq. 10) is at or below this (dimensionless).
      # 0.0 = the optimizer's default: 1.0e-12 for lm, 0.0015 for sgd (paper, Table 1).
      # A solve is published only if its loss is <= max(this, 1.0e-12). Default 0.0.
      loss_threshold: 0.0
      # Training iteration cap per message (count). 0 = the optimizer's default:
      # 50 for lm, 20000 for sgd. Default 0.
      max_iterations: 0

    # Pose guess [x, y, z, roll, pitch, yaw] (m, rad) for the first message.
    # Empty = cold start: the node finds the stable, taut equilibrium itself.
    initial_pose: []

    # Period of the /diagnostics status "cdpr_fk: solver" (s). Default 1.0.
    diagnostics_period: 1.0

    # Diagnostics warn when the latest gravity_wrench is older than this,
    # measured in message stamps against the latest joint_states (s).
    # 0 = never warn. Until the first wrench the robot file's weight is used.
    stale_wrench_timeout: 1.0

    # Consecutive failed solves (no converged, taut pose) after which the warm
    # start is re-seeded by a cold start (count). Default 5.
    cold_start_after_failures: 5

    # Reliability of the sensor subscriptions (joint_states, imu,
    # measured_tensions): "reliable" (default; what replay_node publishes,
    # nothing dropped at 1 kHz) or "best_effort" (needed for drivers
    # publishing with SensorDataQoS).
    input_reliability: reliable

    # Spin loop: "lean" (default; joint_states and gravity_wrench are taken
    # straight from one reused wait set, timers, parameter services and QoS
    # events are served by the same loop: about 40 % less CPU and a lower
    # latency tail at 1 kHz than rclpy.spin) or "rclpy" (rclpy.spin, the
    # general executor; use it if an rclpy release changes the wait-set API).
    executor: lean

    # Estimator: "static" (each message a static equilibrium), "rigid_body"
    # (pose and twist over time; needs platform.inertia in the robot file) or
    # "auto" (rigid_body when it is available and the robot file has
    # platform.inertia, else static). Read at start only. Default auto.
    dynamics:
      model: auto
      # --- rigid_body estimator (docs/dynamics_estimator.md); live parameters.
      # White linear / angular acceleration noise of the process model: what the
      # model does not know (forces, inertia and damping errors), square roots of
      # the spectral densities (m/s^2/sqrt(Hz), rad/s^2/sqrt(Hz)). Defaults 0.01, 0.1.
      process_noise_linear: 0.01
      process_noise_angular: 0.1
      # The model's error in predicting the specific force at the IMU (m/s^2),
      # added in quadrature to the IMU noise of each component. Default 0.15.
      model_accel_std: 0.15
      # Seed prior beyond the static solution's own covariance: [position (m),
      # rotation (rad)] and [velocity (m/s), angular velocity (rad/s)] standard
      # deviations (the platform may already swing). Defaults [0.005, 0.02], [0.1, 1.0].
      initial_pose_std: [0.005, 0.02]
      initial_twist_std: [0.1, 1.0]
      # Longest integration sub-step between two stamps (s). Default 1.0e-3.
      max_step: 1.0e-3
      # Age after which the model Jacobian is evaluated again (s; 0 = at every
      # sub-step; slopes and predicted measurements always are). Default 4.0e-3.
      jacobian_interval: 4.0e-3
      # A joint_states gap longer than this re-seeds from the static solution
      # instead of being integrated (s). Default 0.5.
      max_gap: 0.5
      # Without an active IMU and with the winches still (every undeformed length
      # within still_tolerance (m) for rest_delay (s)), a swing of the estimate
      # decays with rest_time_constant (s; 0 = never): the damping a real platform
      # has beyond the robot file's. Defaults 10.0, 2.0, 1.0e-5.
      rest_time_constant: 10.0
      rest_delay: 2.0
      still_tolerance: 1.0e-5
      # An imu or measured_tensions sample whose normalized innovation squared per
      # row exceeds this is not fused (counted gated); 0 = fuse every sample.
      # Default 0.0.
      innovation_gate: 0.0

    # Configure and activate the (lifecycle) node at start (bool). false = start
    # unconfigured and wait for ~/change_state (configure, activate). Default true.
    autostart: true

    # --- Visualization (RViz, Foxglove; see docs/visualization.md) ---------------
    # Rate of the cable_markers MarkerArray (ns "cables": one LINE_LIST C_1, B_1,
    # C_2, B_2, ... coloured by tension; ns "platform": a CUBE), published from a
    # steady-clock timer with the latest pose's stamp, never per message (Hz).
    # 0 = no markers (the publisher is not created). Default 30.0.
    markers_rate: 30.0

    # Broadcast the transform base_frame -> platform_frame of the latest pose on
    # /tf (bool). Needs tf2_msgs (any ROS 2 install; not on PyPI): without it the
    # node says so once in the log and publishes no TF. Default true.
    publish_tf: true

    # Rate of the /tf broadcast (Hz, > 0), from a steady-clock timer; a pose is
    # broadcast once (tf2 rejects repeated stamps). Default 30.0.
    tf_rate: 30.0

    # First-order covariance of platform_pose_with_covariance (see docs/uncertainty.md).
    uncertainty:
      # Standard deviation of each measured undeformed cable length (m): a list
      # of one value for every cable, or of one per cable in the robot file's
      # order. Default [1.0e-4] (0.1 mm). Write numbers with a decimal point
      # (1.0e-4, not 1e-4, which YAML reads as a string).
      length_std: [1.0e-4]
      # Standard deviation of each component of the wrench input: [force (N),
      # torque (N m)] for every axis, or 6 values [fx, fy, fz, tx, ty, tz].
      # Default [0.1, 0.01]. [0.0, 0.0] = the wrench is exact (then, with fewer
      # than 6 cables, the 6x6 covariance is singular: rank = number of cables).
      wrench_std: [0.1, 0.01]
      # Add the model-parameter covariance of a calibrated robot file (true/false).
      # Without one in the robot file this only logs that it is absent. Default false.
      include_model_parameters: false

    # Fusion of the optional inputs imu and measured_tensions (docs/fk_node.md).
    # The standard deviations apply where a message carries no covariance.
    fusion:
      # Of a load-cell reading on measured_tensions (N). Default 1.0.
      tension_std: 1.0
      # Of the roll and pitch an IMU or inclinometer gives (rad). Default 1.0e-3.
      tilt_std: 1.0e-3
      # Of each specific-force component of the IMU (m/s^2). Default 0.05.
      accel_std: 0.05
      # Of each angular-rate component of the IMU (rad/s). Default 5.0e-3.
      gyro_std: 5.0e-3
      # A sample more than this from the joint_states stamp being solved is not
      # used (counted stale) (s). Default 0.2.
      max_age: 0.2
