#!/usr/bin/env python3
"""Drive fk_node over real topics at 100, 500 and 1000 Hz and measure it.

For each rate a fresh fk_node (namespace /cdpr, cold start) is fed a
simulated spiral (the platform moving at 0.25 m/s) for ``--seconds``; the
benchmark records, per message, the time from publishing the JointState to
receiving its PoseStamped (publisher and receiver are two processes sharing
CLOCK_MONOTONIC; messages matched by stamp), and reads the node's own
solve-time percentiles from /diagnostics, its CPU time and resident memory
from /proc. By default fk_node is pinned to CPU 1 and the benchmark's two
processes to CPU 0 (``--no-pin`` to let the scheduler place them). A final long run at 1 kHz
(``--soak-messages``, default 1e5) checks memory growth. The paper's SGD
settings are measured the same way, and the default solver once more under
``rclpy.spin`` (``executor:=rclpy``) for comparison with the lean loop.

Writes bench/results/node_rate.{json,md}. Run: ``make bench`` or
``.venv/bin/python bench/node_rate.py``.

``--fusion-only``: fk_node at 1 kHz with load cells (``measured_tensions``)
and an IMU at rest (``imu``) published beside the encoders, one of each per
sample with the encoder's stamp, just before it (the simulated tensions plus
0.5 N noise, the up vector through the mount plus 0.02 deg), and the same run
without them as the baseline; the robot file gets an IMU mount if it has
none. Writes bench/results/node_rate_fusion.{json,md}.

``--dynamics-model`` sets fk_node's ``dynamics.model``; ``--imu`` publishes,
before each JointState, the Imu sample of the same stamp of a simulated
moving platform (the robot needs ``platform.inertia`` and an ``imu``
mount). ``--rigid-body`` runs only issue 15's case at 1 kHz with the IMU:
the echo floor (with the IMU stream too), then fk_node in rigid_body with
craft_like_4c_dynamic (4 cables) and craft_8c_dynamic (8 cables) ->
bench/results/node_rate_rigid_body.{json,md}.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
RECEIVER_LOOP = os.environ.get("NODE_RATE_RECEIVER", "lean")   # or "rclpy"
sys.path.insert(0, str(REPO / "tests"))

from harness import executable, ros_environment  # noqa: E402


def proc_stats(pid: int) -> tuple[float, float]:
    """(CPU seconds user+system, resident memory MiB) of a process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss_kib = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kib = int(line.split()[1])
    return cpu, rss_kib / 1024.0


def robot_path(name_or_path: str) -> str:
    """A packaged robot name (e.g. craft_like_4c_pulley) or a robot file path -> the path."""
    from cdpr_fk.robot import packaged_robot_path

    if name_or_path.endswith((".yaml", ".yml")) or Path(name_or_path).exists():
        return name_or_path
    return str(packaged_robot_path(name_or_path))


def make_messages(rate_hz: float, count: int, speed: float, robot_name: str = "craft_like_4c"):
    """JointState messages of the spiral sampled at ``rate_hz`` (looped to ``count``)."""
    from sensor_msgs.msg import JointState

    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot
    from cdpr_fk.simulation import densify, simulate_path, spiral_path

    robot = load_robot(robot_path(robot_name))
    model = KinetostaticModel(robot)
    wps = densify(spiral_path(model), rate_hz, speed)
    n = min(len(wps), count)
    truth = simulate_path(model, wps[:n], check_stability=False)
    # there and back again, so a long run never jumps
    lengths = np.concatenate([truth.undeformed_lengths, truth.undeformed_lengths[::-1]])
    positions = robot.positions_from_undeformed_lengths(lengths)
    msgs = []
    for k in range(count):
        msg = JointState()
        msg.name = list(robot.joint_names)
        msg.position = positions[k % len(positions)].tolist()
        msgs.append(msg)
    return msgs


def make_fusion_messages(rate_hz: float, count: int, speed: float, robot_file: str):
    """(JointState, load-cell JointState, Imu) per sample of the spiral, looped to ``count``."""
    sys.path.insert(0, str(REPO / "bench"))
    from fusion_cost import make_samples

    from cdpr_fk.robot import load_robot
    from cdpr_fk.simulation import densify, spiral_path
    from cdpr_fk.kinetostatics import KinetostaticModel

    robot = load_robot(robot_file)
    n = min(len(densify(spiral_path(KinetostaticModel(robot)), rate_hz, speed)) - 1, count)
    samples = make_samples(robot, n)
    samples = samples + samples[::-1]      # there and back again, so a long run never jumps
    # a message object per sample: each gets its own stamp
    return [tuple(copy.deepcopy(m) for m in samples[k % len(samples)]) for k in range(count)]


def robot_file_with_imu(name_or_path: str, directory: Path) -> str:
    """The robot file, or a copy of it with the IMU mount of bench/fusion_cost.py if it has none."""
    import yaml
    sys.path.insert(0, str(REPO / "bench"))
    from fusion_cost import MOUNT

    path = robot_path(name_or_path)
    data = yaml.safe_load(Path(path).read_text())
    if data.get("imu"):
        return path
    data["imu"] = MOUNT
    out = directory / "robot_with_imu.yaml"
    out.write_text(yaml.safe_dump(data))
    return str(out)


def make_dynamic_messages(rate_hz: float, count: int, robot_name: str):
    """(JointState, Imu) pairs of a simulated moving platform (cdpr_fk.dynamic_simulation).

    The robot (it needs platform.inertia and an imu mount) moves 0.1 m in x and
    back, the IMU reads its specific force and rate with the issue's noise
    (0.02 m/s^2, 0.002 rad/s): what fk_node's rigid_body estimator sees from a
    real platform. Stamps are set by the caller.
    """
    from sensor_msgs.msg import JointState

    from cdpr_fk import dynamic_simulation as ds
    from cdpr_fk.dynamics import RigidBodyModel
    from cdpr_fk.robot import load_robot
    from cdpr_msgs_py import motion

    robot = load_robot(robot_path(robot_name))
    model = RigidBodyModel(robot)
    duration = count / rate_hz
    times = np.arange(0.0, duration + 0.05, 0.01)
    z = 1.0 if robot.num_cables == 4 else 0.9
    start = np.concatenate([model.params[:-1, :2].mean(axis=0), [z, 0.0, 0.0, 0.0]])
    moves = [ds.Move((0.1, 0.0, 0.0), 1.0, 0.5), ds.Move((-0.1, 0.0, 0.0), 1.0, duration / 2)]
    lengths, path = ds.static_commands(model, ds.path_waypoints(times, start, moves))
    x0 = ds.rest_state(model, lengths[0], path.poses[0])
    traj = ds.simulate(model, ds.LengthInput.from_samples(times, lengths), x0, duration,
                       rate=rate_hz)
    rng = np.random.default_rng(0)
    positions = robot.positions_from_undeformed_lengths(traj.lengths)
    pairs = []
    for k in range(count):
        imu = motion.make_imu_message(robot.imu.frame_id, 0.02 ** 2, 0.002 ** 2)
        motion.fill_imu_message(imu, traj.imu[k, :3] + rng.normal(0, 0.02, 3),
                                traj.imu[k, 3:] + rng.normal(0, 0.002, 3))
        js = JointState()
        js.name = list(robot.joint_names)
        js.position = positions[k].tolist()
        pairs.append((js, imu))
    return pairs


def receiver(out_path: str) -> None:
    """Child process: subscribe to platform_pose and /diagnostics, note arrival times.

    Kept out of the publishing process so the two never contend for one GIL;
    ``time.perf_counter`` is CLOCK_MONOTONIC, common to both processes.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("node_rate_receiver")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    stamps, times, diagnostics = [], [], []

    def on_pose(msg):
        times.append(time.perf_counter())
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def on_diag(msg):
        for status in msg.status:
            if status.name.startswith("cdpr_fk"):
                diagnostics.append({kv.key: kv.value for kv in status.values})

    pose_sub = node.create_subscription(PoseStamped, "/cdpr/platform_pose", on_pose, qos)
    cov_stamps = []

    def on_covariance(msg):
        cov_stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    cov_sub = node.create_subscription(PoseWithCovarianceStamped, "/cdpr/platform_pose_with_covariance",
                                       on_covariance, qos)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    try:
        if RECEIVER_LOOP == "lean":
            # the receiver shares CPU 0 with the publisher: the lighter its
            # loop, the less of its own overhead ends up in the latencies
            from cdpr_fk.nodes import lean_spin
            lean_spin.spin(node, {pose_sub: on_pose, cov_sub: on_covariance})
        else:
            rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    Path(out_path).write_text(json.dumps({"stamps": stamps, "times": times, "diagnostics": diagnostics,
                                          "covariance_stamps": cov_stamps}))


def echo_node(imu: bool = False) -> None:
    """Child process: the cheapest possible stand-in for fk_node (no solve, one
    PoseStamped per JointState), to measure what rclpy and DDS alone cost here.
    With ``imu`` it also takes the Imu stream (and does nothing with it)."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node("cdpr_fk", namespace="/cdpr")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
    pub = node.create_publisher(PoseStamped, "platform_pose", qos,
                                event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
    pose = PoseStamped()

    def on_joint_state(msg):
        pose.header.stamp = msg.header.stamp
        pub.publish(pose)

    node.create_subscription(JointState, "joint_states", on_joint_state, qos,
                             event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
    if imu:
        from sensor_msgs.msg import Imu
        node.create_subscription(Imu, "imu", lambda msg: None, qos,
                                 event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass


def run_rate(rate_hz: float, seconds: float, args, extra_params=(), echo=False,
             fusion=None, robot=None, imu=None) -> dict:
    """One fk_node at ``rate_hz``.

    ``fusion``: "on" / "off" (load-cell and IMU-at-rest messages published or
    not); ``imu``: a simulated moving platform's IMU sample before each
    JointState (default ``args.imu``); ``robot``: default ``args.robot``.
    """
    import tempfile

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu, JointState

    count = int(rate_hz * seconds)
    robot = robot or args.robot
    imu = args.imu if imu is None else imu
    sensors = None                      # per sample: the messages published just before it
    sensor_topics = ()
    if imu:
        pairs = make_dynamic_messages(rate_hz, count, robot)
        msgs, sensors = [p[0] for p in pairs], [p[1:] for p in pairs]
        sensor_topics = (("/cdpr/imu", Imu),)
    elif fusion is None:
        msgs = make_messages(rate_hz, count, args.speed, robot)
    else:
        samples = make_fusion_messages(rate_hz, count, args.speed, robot)
        msgs = [s[0] for s in samples]
        if fusion == "on":
            sensors = [s[1:] for s in samples]
            sensor_topics = (("/cdpr/measured_tensions", JointState), ("/cdpr/imu", Imu))
    if robot != "craft_like_4c":
        extra_params = ("-p", f"robot_description:={robot_path(robot)}", *extra_params)
    received_file = Path(tempfile.mkstemp(suffix=".json")[1])
    with ros_environment() as env:
        if args.transport != "UDPv4":
            env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
            os.environ.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
            if args.transport != "DEFAULT":
                env["FASTDDS_BUILTIN_TRANSPORTS"] = os.environ["FASTDDS_BUILTIN_TRANSPORTS"] = args.transport
        if args.dynamics_model and not any("dynamics.model" in p for p in extra_params):
            extra_params = (*extra_params, "-p", f"dynamics.model:={args.dynamics_model}")
        cmd = [executable("fk_node"), "--ros-args", "-r", "__ns:=/cdpr", "--log-level", "warn", *extra_params]
        if echo:
            cmd = [sys.executable, __file__, "--echo-node"] + (["--imu"] if imu else [])
        node_proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        recv_proc = subprocess.Popen([sys.executable, __file__, "--receiver", str(received_file)], env=env)
        if args.pin and (os.cpu_count() or 1) >= 2:
            # fk_node gets a core of its own, as on a controller PC; the
            # benchmark's publisher and receiver share the other one
            os.sched_setaffinity(node_proc.pid, {1})
            os.sched_setaffinity(recv_proc.pid, {0})
            os.sched_setaffinity(0, {0})
        rclpy.init()
        node = rclpy.create_node("node_rate_publisher")
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        pub = node.create_publisher(JointState, "/cdpr/joint_states", qos)
        sensor_pubs = [node.create_publisher(kind, topic, qos) for topic, kind in sensor_topics]
        deadline = time.monotonic() + 60.0
        while (pub.get_subscription_count() == 0 or node.count_subscribers("/cdpr/platform_pose") < 2
               or any(p.get_subscription_count() == 0 for p in sensor_pubs)) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        # first message: the cold start (a seed in rigid_body), not timed
        warm = msgs[0]
        warm.header.stamp.sec = 1
        if imu:    # one period before the timed samples (no gap to re-seed on)
            warm.header.stamp.sec, warm.header.stamp.nanosec = 1, 1_000_000_000 - int(1e9 / rate_hz)
        pub.publish(warm)
        time.sleep(2.0)
        cpu0, rss0 = proc_stats(node_proc.pid)
        wall0 = time.perf_counter()
        period = 1.0 / rate_hz
        sent = np.empty(len(msgs))
        # stamps 1 us apart are fine for a static solve; a dynamic estimate needs the real
        # period between its samples (it integrates the platform from stamp to stamp)
        spacing = int(round(1e9 / rate_hz)) if imu else 1000
        keys = 2_000_000_000 + np.arange(len(msgs)) * spacing
        for k, msg in enumerate(msgs):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(keys[k]), 1_000_000_000)
            for extra in (sensors[k] if sensors is not None else ()):
                extra.header.stamp.sec, extra.header.stamp.nanosec = msg.header.stamp.sec, msg.header.stamp.nanosec
        next_t = time.perf_counter()
        for k, msg in enumerate(msgs):
            while True:             # sleep most of the period, spin the last 0.3 ms
                now = time.perf_counter()
                if now >= next_t:
                    break
                if next_t - now > 3e-4:
                    time.sleep(next_t - now - 2e-4)
            for sensor_pub, extra in zip(sensor_pubs, sensors[k] if sensors is not None else ()):
                sensor_pub.publish(extra)       # the sensor samples of the same stamp just before
            sent[k] = time.perf_counter()
            pub.publish(msg)
            next_t += period
        time.sleep(1.0)
        wall1 = time.perf_counter()
        cpu1, rss1 = proc_stats(node_proc.pid)
        time.sleep(max(1.5, 0.0))    # one more diagnostics period
        node.destroy_node()
        rclpy.shutdown()
        for proc in (recv_proc, node_proc):
            proc.send_signal(signal.SIGINT)
        for proc in (recv_proc, node_proc):
            try:
                proc.communicate(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
    data = json.loads(received_file.read_text()) if received_file.stat().st_size else \
        {"stamps": [], "times": [], "diagnostics": []}
    received_file.unlink()
    arrival = dict(zip(data["stamps"], data["times"]))
    lat = np.array([arrival[int(key)] - sent[k] for k, key in enumerate(keys) if int(key) in arrival]) * 1e3
    last = data["diagnostics"][-1] if data["diagnostics"] else {}

    def diag_value(fragment):
        for key, value in last.items():
            if fragment in key:
                try:
                    return float(value)
                except ValueError:
                    return value
        return None

    return {
        "rate_hz": rate_hz, "messages_sent": len(msgs), "poses_received": int(len(lat)),
        "published_fraction": float(len(lat) / max(len(msgs), 1)),
        "covariances_received": len(set(data.get("covariance_stamps", [])) & set(int(k) for k in keys)),
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if len(lat) else None,
                       "p99": float(np.percentile(lat, 99)) if len(lat) else None,
                       "max": float(lat.max()) if len(lat) else None},
        "solve_time_ms": {"p50": diag_value("time p50"), "p99": diag_value("time p99")},
        "fused_samples": diag_value("fused samples"),
        "cpu_fraction_of_one_core": float((cpu1 - cpu0) / (wall1 - wall0)),
        "rss_mib": {"start": rss0, "end": rss1},
        "duration_s": wall1 - wall0,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0, 1000.0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--robot", default="craft_like_4c",
                        help="packaged robot name or robot file (default craft_like_4c); "
                             "e.g. craft_like_4c_pulley")
    parser.add_argument("--speed", type=float, default=0.25)
    parser.add_argument("--soak-messages", type=int, default=100_000)
    parser.add_argument("--sgd-rates", type=float, nargs="*", default=[100.0, 1000.0])
    parser.add_argument("--transport", default="DEFAULT",
                        help="FASTDDS_BUILTIN_TRANSPORTS for both processes (DEFAULT = Fast DDS's own: "
                             "shared memory + UDPv4, what a controller PC runs; the tests use UDPv4)")
    parser.add_argument("--out", default=str(RESULTS))
    parser.add_argument("--no-pin", dest="pin", action="store_false",
                        help="do not pin fk_node to CPU 1 and the benchmark's processes to CPU 0")
    parser.add_argument("--baseline-only", action="store_true",
                        help="only measure the rclpy echo baseline at 1 kHz and add it to the results")
    parser.add_argument("--covariance-only", action="store_true",
                        help="only fk_node at 1 kHz, counting poses and covariances -> node_rate_covariance.*")
    parser.add_argument("--fusion-only", action="store_true",
                        help="only fk_node at 1 kHz with and without load cells and IMU -> node_rate_fusion.*")
    parser.add_argument("--dynamics-model", default=None, choices=("static", "rigid_body", "auto"),
                        help="fk_node's dynamics.model (default: its own default, auto)")
    parser.add_argument("--imu", action="store_true",
                        help="also publish an Imu sample before each JointState (a simulated moving "
                             "platform; the robot needs platform.inertia and an imu mount)")
    parser.add_argument("--rigid-body", action="store_true",
                        help="only the rigid_body runs of issue 15 at 1 kHz with the IMU: the echo floor "
                             "with the IMU stream, 4 cables (craft_like_4c_dynamic) and 8 cables "
                             "(craft_8c_dynamic) -> node_rate_rigid_body.*")
    parser.add_argument("--receiver", help=argparse.SUPPRESS)
    parser.add_argument("--echo-node", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.receiver:
        return receiver(args.receiver)
    if args.echo_node:
        return echo_node(args.imu)
    command = "python bench/node_rate.py " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.covariance_only:
        return covariance_run(args, command)
    if args.fusion_only:
        return fusion_run(args, command)
    if args.rigid_body:
        return rigid_body_run(args, command)
    baseline = {"command": command, **run_rate(1000.0, args.seconds, args, echo=True)}
    print(json.dumps(baseline), flush=True)
    if args.baseline_only:
        results = json.loads((Path(args.out) / "node_rate.json").read_text())
        results["rclpy_echo_baseline"] = baseline
        (Path(args.out) / "node_rate.json").write_text(json.dumps(results, indent=2) + "\n")
        write_markdown(results, Path(args.out))
        return None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"machine": f"{platform.processor() or platform.machine()}; {os.cpu_count()} cores",
               "transport": args.transport, "pinned": bool(args.pin), "robot": args.robot,
               "command": "python bench/node_rate.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "ufknn_lm": [], "ufknn_sgd_paper": [], "soak": None, "rclpy_echo_baseline": baseline,
               "ufknn_lm_rclpy_executor": None}
    for rate in args.rates:
        r = run_rate(rate, args.seconds, args)
        results["ufknn_lm"].append(r)
        print(json.dumps(r), flush=True)
    sgd = ["-p", "ufknn.optimizer:=sgd", "-p", "ufknn.learning_rate:=0.0001", "-p", "ufknn.mu:=50.0",
           "-p", "ufknn.loss_threshold:=0.0015", "-p", "ufknn.hidden_nodes:=160"]
    for rate in args.sgd_rates:
        r = run_rate(rate, args.seconds, args, sgd)
        results["ufknn_sgd_paper"].append(r)
        print(json.dumps(r), flush=True)
    # the same node under rclpy.spin (parameter executor:=rclpy), for comparison
    r = run_rate(1000.0, args.seconds, args, ["-p", "executor:=rclpy"])
    results["ufknn_lm_rclpy_executor"] = r
    print(json.dumps(r), flush=True)
    if args.soak_messages:
        r = run_rate(1000.0, args.soak_messages / 1000.0, args)
        results["soak"] = r
        print(json.dumps(r), flush=True)
    (out / "node_rate.json").write_text(json.dumps(results, indent=2) + "\n")
    write_markdown(results, out)


def covariance_run(args, command: str) -> None:
    """fk_node at 1 kHz with platform_pose_with_covariance: poses and covariances received."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    r = run_rate(1000.0, args.seconds, args)
    r["covariance_fraction"] = r["covariances_received"] / max(r["messages_sent"], 1)
    results = {"machine": f"{platform.processor() or platform.machine()}; {os.cpu_count()} cores",
               "command": command, "pinned": bool(args.pin), "run": r}
    (out / "node_rate_covariance.json").write_text(json.dumps(results, indent=2) + "\n")
    lat, st = r["latency_ms"], r["solve_time_ms"]
    lines = ["# fk_node at 1 kHz with the covariance on\n", f"Command: `{command}`  ",
             f"Machine: {results['machine']}\n",
             "| rate Hz | sent | poses | covariances | latency p50 / p99 / max ms | solve p50 / p99 ms | CPU (1 core) |",
             "|---|---|---|---|---|---|---|",
             f"| {r['rate_hz']:.0f} | {r['messages_sent']} | {100 * r['published_fraction']:.2f} % | "
             f"{100 * r['covariance_fraction']:.2f} % | {lat['p50']:.3f} / {lat['p99']:.3f} / {lat['max']:.3f} | "
             f"{st['p50']} / {st['p99']} | {100 * r['cpu_fraction_of_one_core']:.0f} % |"]
    (out / "node_rate_covariance.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def fusion_run(args, command: str) -> None:
    """fk_node at 1 kHz without and with load cells + IMU beside the encoders, same run."""
    import tempfile

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        args.robot = robot_file_with_imu(args.robot, Path(tmp))
        runs = {mode: run_rate(1000.0, args.seconds, args, fusion=mode) for mode in ("off", "on")}
    results = {"machine": f"{platform.processor() or platform.machine()}; {os.cpu_count()} cores",
               "command": command, "pinned": bool(args.pin), "runs": runs}
    (out / "node_rate_fusion.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["# fk_node at 1 kHz with load cells and IMU fused\n", f"Command: `{command}`  ",
             f"Machine: {results['machine']}\n",
             "| inputs | sent | poses | fused samples | latency p50 / p99 / max ms | solve p50 / p99 ms | CPU (1 core) |",
             "|---|---|---|---|---|---|---|"]
    for mode, r in runs.items():
        lat, st = r["latency_ms"], r["solve_time_ms"]
        label = "encoders + load cells + IMU" if mode == "on" else "encoders only"
        lines.append(f"| {label} | {r['messages_sent']} | {100 * r['published_fraction']:.2f} % | "
                     f"{r['fused_samples']} | {lat['p50']:.3f} / {lat['p99']:.3f} / {lat['max']:.3f} | "
                     f"{st['p50']} / {st['p99']} | {100 * r['cpu_fraction_of_one_core']:.0f} % |")
    (out / "node_rate_fusion.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def rigid_body_run(args, command: str) -> None:
    """fk_node in rigid_body at 1 kHz with the IMU: 4 and 8 cables, and the echo floor of the run."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    params = ["-p", "dynamics.model:=rigid_body"]
    floor_label = "rclpy echo, no solve (floor)"
    runs = {floor_label: run_rate(1000.0, args.seconds, args, echo=True,
                                  robot="craft_like_4c_dynamic", imu=True)}
    print(json.dumps(runs), flush=True)
    for label, robot in (("rigid_body, 4 cables", "craft_like_4c_dynamic"),
                         ("rigid_body, 8 cables", "craft_8c_dynamic")):
        runs[label] = run_rate(1000.0, args.seconds, args, params, robot=robot, imu=True)
        print(json.dumps(runs[label]), flush=True)
    floor = runs[floor_label]["latency_ms"]["p99"]
    results = {"machine": f"{platform.processor() or platform.machine()}; {os.cpu_count()} cores",
               "load_average_1min": os.getloadavg()[0], "command": command, "pinned": bool(args.pin),
               "transport": args.transport, "runs": runs,
               "targets": "100 % published; latency p99 <= 1.2 x the echo floor's p99 (same run)"}
    (out / "node_rate_rigid_body.json").write_text(json.dumps(results, indent=2) + "\n")
    fmt = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
    lines = ["# fk_node in rigid_body at 1 kHz with the IMU (1 kHz too)\n", f"Command: `{command}`  ",
             f"Machine: {results['machine']}, 1-min load average {results['load_average_1min']:.1f} "
             "at the end\n",
             "| run | sent | published | latency p50 / p99 / max ms | p99 / echo p99 | filter step p50 / p99 ms | CPU (1 core) |",
             "|---|---|---|---|---|---|---|"]
    for label, r in runs.items():
        lat, st = r["latency_ms"], r["solve_time_ms"]
        ratio = "-" if lat["p99"] is None or not floor else f"{lat['p99'] / floor:.2f}"
        lines.append(f"| {label} | {r['messages_sent']} | {100 * r['published_fraction']:.2f} % | "
                     f"{fmt(lat['p50'])} / {fmt(lat['p99'])} / {fmt(lat['max'])} | {ratio} | "
                     f"{st['p50']} / {st['p99']} | {100 * r['cpu_fraction_of_one_core']:.0f} % |")
    (out / "node_rate_rigid_body.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_markdown(results: dict, out: Path) -> None:
    lines = ["# fk_node rate benchmark\n", f"Command: `{results['command']}`  ", f"Machine: {results['machine']}\n",
             "| solver | rate Hz | sent | published | latency p50 / p99 / max ms | solve p50 / p99 ms | CPU (1 core) | RSS start / end MiB |",
             "|---|---|---|---|---|---|---|---|"]
    rows = [("ufknn lm", r) for r in results["ufknn_lm"]] + [("ufknn sgd (paper)", r) for r in results["ufknn_sgd_paper"]]
    if results["soak"]:
        rows.append(("ufknn lm, soak", results["soak"]))
    if results.get("ufknn_lm_rclpy_executor"):
        rows.append(("ufknn lm, executor:=rclpy (rclpy.spin)", results["ufknn_lm_rclpy_executor"]))
    if results.get("rclpy_echo_baseline"):
        rows.append(("rclpy echo, no solve (floor)", results["rclpy_echo_baseline"]))
    for label, r in rows:
        lat, st = r["latency_ms"], r["solve_time_ms"]
        fmt = lambda v: "-" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
        lines.append(f"| {label} | {r['rate_hz']:.0f} | {r['messages_sent']} | {100 * r['published_fraction']:.2f} % | "
                     f"{fmt(lat['p50'])} / {fmt(lat['p99'])} / {fmt(lat['max'])} | {fmt(st['p50'])} / {fmt(st['p99'])} | "
                     f"{100 * r['cpu_fraction_of_one_core']:.0f} % | {r['rss_mib']['start']:.1f} / {r['rss_mib']['end']:.1f} |")
    (out / "node_rate.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
