# Parameters of compare_node (node name cdpr_compare), usually in namespace /cdpr.
# Subscribes platform_pose, cable_tensions, platform_pose_with_covariance,
# platform_odometry (relative) and the ground truth /laser_tracker/pose,
# /laser_tracker/twist, /load_cells/tensions, and /diagnostics; compares each FK
# pose with the truth interpolated to its stamp through the registration below
# (docs/lab_recordings.md) and writes summary.json, samples.csv and PNG figures
# when it finishes (SIGINT, expected_samples, idle_timeout).
# Every value below is the default. Units are SI (s, m, rad) unless stated.
/**:
  ros__parameters:
    # Without a clock model (registration.clock_* zero and not estimated): a
    # ground-truth message whose stamp is within this of the FK stamp is taken
    # as it is; others are interpolated (s). Default 1.0e-4.
    stamp_tolerance: 1.0e-4

    # Directory for summary.json, samples.csv and the figures, written on
    # shutdown (created if missing; path). Default "reports/latest".
    report_dir: reports/latest

    # Robot description YAML (path). When given, the report adds the
    # cable-length error figure. Empty = no cable-length figure. Default "".
    robot_description: ""

    # > 0: the caller expects this many FK poses with a truth (count): the node
    # writes the report and exits 0 as soon as they are matched; if it stops
    # (SIGINT, idle_timeout) with fewer, the report is still written, a warning
    # says how many matched, and the exit code is 2. 0 = no expectation: run
    # until SIGINT or idle_timeout, exit 0. Default 0.
    # Whatever this is, a report with no matched sample has null errors
    # (never 0.0) and a warning line in the log.
    expected_samples: 0

    # > 0: write the report and exit after this long without any message (s),
    # counted from the start (an empty bag or a wrong namespace finishes too)
    # (exit 0, or 2 if expected_samples were not all matched). 0 = run until
    # SIGINT. Default 0.0.
    idle_timeout: 0.0

    # Two tracker readings further apart than this bracket no FK pose: a
    # line-of-sight dropout, the poses in it are unmatched (s). Default 0.05.
    max_gap: 0.05

    # A scored error above this many robust sigmas (median-based) and 0.1 mm,
    # in a run of at most 2 samples (a bad tracker reading), is left out of the
    # errors and counted (sigmas; 0 = keep every sample). Default 10.0.
    outlier_threshold: 10.0

    registration:
      # Pose of the tracker frame in the base frame [x, y, z, roll, pitch, yaw]
      # (m, rad; R = Rz Ry Rx as for poses). Default identity.
      base_from_tracker: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      # The tracker's target on the platform [x, y, z] (m, platform frame), or
      # [x, y, z, roll, pitch, yaw] for a 6-DOF marker body. Default zeros (P).
      target_offset: [0.0, 0.0, 0.0]
      # Truth stamp = FK stamp + clock_offset + 1e-6 clock_drift (FK stamp -
      # first FK stamp): offset (s) and drift (ppm). Default 0.0, 0.0.
      clock_offset: 0.0
      clock_drift: 0.0
      # Estimated (fitted on the first half of the matched poses, errors on the
      # second): any of base_from_tracker, target_offset, clock_offset,
      # clock_drift, or all; a list or comma-separated. Default "" = none.
      estimate: ""
