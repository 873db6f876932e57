"""
``python -m cdpr_fk.demo`` (``make demo``): replay -> fk_node -> compare_node.

In a fresh ROS domain (reserved through domain_coordinator, localhost only)
it starts fk_node and compare_node in /cdpr, replays the bundled SIMULATED
hardware-like recording, waits for compare_node to finish (it stops by itself
after the recording's number of samples), stops the other nodes with SIGINT
and prints the error table and where the report and figures are.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_BAG = REPO_ROOT / 'recordings' / 'craft_like_4c_hardware_like.mcap'
DEFAULT_REPORT_DIR = Path('reports') / 'demo'
TIMEOUT_S = 110.0


def _command(script: str, module: str) -> list[str]:
    exe = Path(sys.executable).parent / script
    if exe.exists():
        return [str(exe)]
    return [sys.executable, '-m', module]


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _pump(stream, prefix: str, sink, echo: bool) -> None:
    for line in stream:
        sink.write(line)
        sink.flush()
        if echo:
            print(f'{prefix} {line.rstrip()}', flush=True)


def main(argv=None) -> int:
    # the summary line (ament_pep257 puts it on the docstring's second line)
    ap = argparse.ArgumentParser(prog='python -m cdpr_fk.demo',
                                 description=__doc__.strip().split('\n')[0])
    ap.add_argument('--bag', default=str(DEFAULT_BAG),
                    help='bag to replay (directory, .mcap or .db3)')
    ap.add_argument('--report-dir', default=str(DEFAULT_REPORT_DIR))
    ap.add_argument('--robot', default=None,
                    help='robot YAML (default: the packaged craft_like_4c)')
    ap.add_argument('--rate', type=float, default=1.0, help='replay rate (default 1.0)')
    ap.add_argument('--topics', nargs='*', default=None,
                    help='replay only these topics (default: all; replay_node waits for a '
                         'subscriber on each)')
    args = ap.parse_args(argv)

    import domain_coordinator

    from cdpr_fk.robot import packaged_robot_path
    from cdpr_msgs_py import bags, topics

    bag = Path(args.bag)
    try:
        with bags.open_bag(bag) as reader:
            counts = {name: t.message_count for name, t in reader.topics.items()}
    except bags.BagError as exc:
        print(f'demo: error: {exc}', file=sys.stderr)
        return 1
    wait_topics = [topics.RECORDED_JOINT_STATES, topics.LASER_TRACKER_POSE,
                   topics.LASER_TRACKER_TWIST, topics.LOAD_CELL_TENSIONS]
    expected = counts.get(topics.LASER_TRACKER_POSE) or counts.get(topics.RECORDED_JOINT_STATES)
    robot = args.robot or str(packaged_robot_path('craft_like_4c'))
    report_dir = Path(args.report_dir)
    log_dir = report_dir / 'logs'
    log_dir.mkdir(parents=True, exist_ok=True)
    for stale in ('summary.json', 'samples.csv'):
        (report_dir / stale).unlink(missing_ok=True)

    sidecar = bag.with_suffix('.yaml')
    origin = (f'SIMULATED data, see {sidecar.name}' if bag.is_file() and sidecar.is_file()
              else 'no cdpr_sim sidecar')
    print(f'demo: replaying {bag} ({expected} samples; {origin})', flush=True)
    t_start = time.monotonic()
    with domain_coordinator.domain_id() as domain:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                   FASTDDS_BUILTIN_TRANSPORTS=os.environ.get('FASTDDS_BUILTIN_TRANSPORTS',
                                                             'UDPv4'),
                   PYTHONUNBUFFERED='1')
        # One BLAS thread per node: OpenBLAS's default pool oversubscribes small machines
        # (fk_node's cold start went from ~0.5 s to 10-15 s on 2 cores).
        env.setdefault('OPENBLAS_NUM_THREADS', '1')
        env.setdefault('OMP_NUM_THREADS', '1')
        print(f'demo: ROS_DOMAIN_ID={domain}', flush=True)
        procs: dict[str, subprocess.Popen] = {}
        logs = {name: open(log_dir / f'{name}.log', 'w')
                for name in ('fk_node', 'compare_node', 'replay_node')}
        threads = []
        try:
            procs['fk_node'] = subprocess.Popen(
                _command('fk_node', 'cdpr_fk.nodes.fk_node')
                + ['--ros-args', '-r', '__ns:=/cdpr', '-p', f'robot_description:={robot}'],
                env=env, stdout=logs['fk_node'], stderr=subprocess.STDOUT, text=True)
            procs['compare_node'] = subprocess.Popen(
                _command('compare_node', 'cdpr_fk.nodes.compare_node')
                + ['--ros-args', '-r', '__ns:=/cdpr', '-p', f'report_dir:={report_dir}',
                   '-p', f'robot_description:={robot}', '-p', f'expected_samples:={expected}',
                   '-p', 'idle_timeout:=30.0'],
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            compare_out: list[str] = []

            def pump_compare():
                for line in procs['compare_node'].stdout:
                    logs['compare_node'].write(line)
                    logs['compare_node'].flush()
                    compare_out.append(line)
            th = threading.Thread(target=pump_compare, daemon=True)
            th.start()
            threads.append(th)
            procs['replay_node'] = subprocess.Popen(
                _command('replay_node', 'cdpr_fk.nodes.replay_node')
                + ['--ros-args', '-p', f'bag:={bag}', '-p', f'rate:={args.rate}',
                   '-p', 'wait_for_subscribers:=30.0',
                   # the truth topics too: compare_node may come up after fk_node
                   '-p', f"wait_for_topics:=[{', '.join(wait_topics)}]"]
                + (['-p', f"topics:=[{', '.join(args.topics)}]"] if args.topics else []),
                env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            th = threading.Thread(target=_pump, args=(procs['replay_node'].stdout, '[replay]',
                                                      logs['replay_node'], True), daemon=True)
            th.start()
            threads.append(th)

            deadline = t_start + TIMEOUT_S
            while procs['compare_node'].poll() is None and time.monotonic() < deadline:
                if procs['fk_node'].poll() is not None:
                    print('demo: error: fk_node exited early (see '
                          f'{log_dir / "fk_node.log"})', file=sys.stderr)
                    break
                time.sleep(0.1)
            if procs['compare_node'].poll() is None:
                print('demo: compare_node did not finish in time; stopping it (SIGINT) so it '
                      'writes the report', file=sys.stderr)
        finally:
            for name in ('replay_node', 'compare_node', 'fk_node'):
                if name in procs:
                    _stop(procs[name], timeout=20.0)
            for th in threads:
                th.join(timeout=5.0)
            for f in logs.values():
                f.close()

    out = ''.join(compare_out)
    table = [ln for ln in out.splitlines() if not ln.startswith('[')]
    print('\n'.join(table), flush=True)
    summary = report_dir / 'summary.json'
    elapsed = time.monotonic() - t_start
    if not summary.exists():
        print(f'demo: error: no report was written (logs in {log_dir})', file=sys.stderr)
        return 1
    figures = sorted(report_dir.glob('*.png'))
    print(f'\ndemo: finished in {elapsed:.1f} s', flush=True)
    print(f'demo: summary: {summary.resolve()}')
    print(f'demo: samples: {(report_dir / "samples.csv").resolve()}')
    print('demo: figures: ' + ', '.join(str(p.resolve()) for p in figures))
    print(f'demo: node logs: {log_dir.resolve()}')
    return 0 if procs['compare_node'].returncode == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
