#!/usr/bin/env python3
"""Drive fk_node over real topics at 100, 500 and 1000 Hz and measure it.

For each rate a fresh fk_node (namespace /cdpr, cold start) is fed a
simulated spiral (the platform moving at 0.25 m/s) for ``--seconds``; the
benchmark records, per message, the time from publishing the JointState to
receiving its PoseStamped (same process, same monotonic clock, matched by
stamp), and reads the node's own solve-time percentiles from /diagnostics,
its CPU time and resident memory from /proc. A final long run at 1 kHz
(``--soak-messages``, default 1e5) checks memory growth. The paper's SGD
settings are measured the same way.

Writes bench/results/node_rate.{json,md}. Run: ``make bench`` or
``.venv/bin/python bench/node_rate.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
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


def make_messages(rate_hz: float, count: int, speed: float):
    """JointState messages of the spiral sampled at ``rate_hz`` (looped to ``count``)."""
    from sensor_msgs.msg import JointState

    from cdpr_fk.kinetostatics import KinetostaticModel
    from cdpr_fk.robot import load_robot, packaged_robot_path
    from cdpr_fk.simulation import densify, simulate_path, spiral_path

    robot = load_robot(packaged_robot_path("craft_like_4c"))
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


def run_rate(rate_hz: float, seconds: float, args, extra_params=()) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    count = int(rate_hz * seconds)
    msgs = make_messages(rate_hz, count, args.speed)
    with ros_environment() as env:
        cmd = [executable("fk_node"), "--ros-args", "-r", "__ns:=/cdpr", "--log-level", "warn", *extra_params]
        node_proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        rclpy.init()
        node = rclpy.create_node("node_rate_bench")
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        pub = node.create_publisher(JointState, "/cdpr/joint_states", qos)
        sent: dict[int, float] = {}
        received: dict[int, float] = {}
        diagnostics: list[dict] = []

        def on_pose(msg):
            received[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec] = time.perf_counter()

        def on_diag(msg):
            for status in msg.status:
                if status.name.startswith("cdpr_fk"):
                    diagnostics.append({kv.key: kv.value for kv in status.values})

        node.create_subscription(PoseStamped, "/cdpr/platform_pose", on_pose, qos)
        node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=executor.spin, daemon=True)
        spinner.start()
        deadline = time.monotonic() + 60.0
        while (pub.get_subscription_count() == 0 or node.count_publishers("/cdpr/platform_pose") == 0) \
                and time.monotonic() < deadline:
            time.sleep(0.05)
        # first message: the cold start (and numba cache load), not timed
        warm = msgs[0]
        warm.header.stamp.sec = 1
        pub.publish(warm)
        while not received and time.monotonic() < deadline:
            time.sleep(0.01)
        received.clear()
        time.sleep(0.5)
        cpu0, rss0 = proc_stats(node_proc.pid)
        wall0 = time.perf_counter()
        period = 1.0 / rate_hz
        next_t = time.perf_counter()
        for k, msg in enumerate(msgs):
            key = 2_000_000_000 + k * 1000
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(key, 1_000_000_000)
            while True:             # sleep most of the period, spin the last 0.3 ms
                now = time.perf_counter()
                if now >= next_t:
                    break
                if next_t - now > 3e-4:
                    time.sleep(next_t - now - 2e-4)
            sent[key] = time.perf_counter()
            pub.publish(msg)
            next_t += period
        time.sleep(1.0)
        wall1 = time.perf_counter()
        cpu1, rss1 = proc_stats(node_proc.pid)
        diag_deadline = time.monotonic() + 3.0
        n_diag = len(diagnostics)
        while len(diagnostics) == n_diag and time.monotonic() < diag_deadline:
            time.sleep(0.05)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.shutdown()
        node_proc.send_signal(signal.SIGINT)
        try:
            node_proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            node_proc.kill()
    lat = np.array([received[k] - sent[k] for k in sent if k in received]) * 1e3
    last = diagnostics[-1] if diagnostics else {}

    def diag_value(fragment):
        for key, value in last.items():
            if fragment in key:
                try:
                    return float(value)
                except ValueError:
                    return value
        return None

    return {
        "rate_hz": rate_hz, "messages_sent": len(sent), "poses_received": int(len(lat)),
        "published_fraction": float(len(lat) / max(len(sent), 1)),
        "latency_ms": {"p50": float(np.percentile(lat, 50)) if len(lat) else None,
                       "p99": float(np.percentile(lat, 99)) if len(lat) else None,
                       "max": float(lat.max()) if len(lat) else None},
        "solve_time_ms": {"p50": diag_value("p50"), "p99": diag_value("p99")},
        "cpu_fraction_of_one_core": float((cpu1 - cpu0) / (wall1 - wall0)),
        "rss_mib": {"start": rss0, "end": rss1},
        "duration_s": wall1 - wall0,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 500.0, 1000.0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--speed", type=float, default=0.25)
    parser.add_argument("--soak-messages", type=int, default=100_000)
    parser.add_argument("--sgd-rates", type=float, nargs="*", default=[100.0, 1000.0])
    parser.add_argument("--out", default=str(RESULTS))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"machine": f"{platform.processor() or platform.machine()}; {os.cpu_count()} cores",
               "command": "python bench/node_rate.py " + " ".join(argv if argv is not None else sys.argv[1:]),
               "ufknn_lm": [], "ufknn_sgd_paper": [], "soak": None}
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
    if args.soak_messages:
        r = run_rate(1000.0, args.soak_messages / 1000.0, args)
        results["soak"] = r
        print(json.dumps(r), flush=True)
    (out / "node_rate.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["# fk_node rate benchmark\n", f"Command: `{results['command']}`  ", f"Machine: {results['machine']}\n",
             "| solver | rate Hz | sent | published | latency p50 / p99 / max ms | solve p50 / p99 ms | CPU (1 core) | RSS start / end MiB |",
             "|---|---|---|---|---|---|---|---|"]
    rows = [("ufknn lm", r) for r in results["ufknn_lm"]] + [("ufknn sgd (paper)", r) for r in results["ufknn_sgd_paper"]]
    if results["soak"]:
        rows.append(("ufknn lm, soak", results["soak"]))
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
