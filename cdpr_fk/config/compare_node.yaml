# Parameters of compare_node (node name cdpr_compare), usually in namespace /cdpr.
# Subscribes platform_pose, cable_tensions (relative) and the ground truth
# /laser_tracker/pose, /load_cells/tensions; pairs them by header.stamp and
# writes summary.json, samples.csv and PNG figures on shutdown (SIGINT).
# Every value below is the default. Units are SI (s).
/**:
  ros__parameters:
    # Pair an FK message with a ground-truth message when their header stamps
    # differ by at most this much (s). Default 1.0e-4.
    stamp_tolerance: 1.0e-4

    # Directory for summary.json, samples.csv and the figures, written on
    # shutdown (created if missing; path). Default "reports/latest".
    report_dir: reports/latest

    # Robot description YAML (path). When given, the report adds the
    # cable-length error figure. Empty = no cable-length figure. Default "".
    robot_description: ""

    # > 0: the caller expects this many matched pose pairs (count): the node
    # writes the report and exits 0 as soon as they are matched; if it stops
    # (SIGINT, idle_timeout) with fewer, the report is still written, a warning
    # says how many matched, and the exit code is 2. 0 = no expectation: run
    # until SIGINT or idle_timeout, exit 0. Default 0.
    # Whatever this is, a report with no matched sample has null errors
    # (never 0.0) and a warning line in the log.
    expected_samples: 0

    # > 0: write the report and exit after this long without any message (s)
    # (exit 0, or 2 if expected_samples were not all matched). 0 = run until
    # SIGINT. Default 0.0.
    idle_timeout: 0.0
