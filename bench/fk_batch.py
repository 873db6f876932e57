#!/usr/bin/env python3
"""
cdpr_fk_batch throughput and memory on long 1 kHz encoder-only bags (issue 17, item 7).

Makes one bag per ``--minutes`` value: 1 kHz ``/cdpr/joint_states`` only, the
dense spiral of ``bench/fk_call_cost.py`` (craft_like_4c, 0.25 m/s) up and back
down, repeated. Runs the installed ``cdpr_fk_batch`` on each (with the
covariance, the default, and with ``--no-covariance``) as a subprocess and
takes from each run: the message loop's wall and CPU time (the tool's last
line), the process's peak RSS (``os.wait4``). In the same run, on the first
``--profile-messages`` messages of the first bag, it measures the baseline and
where the time goes (CPU time per message, this process, one stage at a time):
reading the bag, decoding, fk_node's processor (with and without the
covariance), the bare solve (``solver.solve_into`` over the same lengths: the
floor), encoding and writing the outputs; and a cProfile of the tool's loop.

Writes ``bench/results/fk_batch.{json,md}``. Run (the target: >= 50 000
JointStates/s on one core):
``.venv/bin/python bench/fk_batch.py [--minutes 1 5] [--profile-messages 20000]``.
"""
import os

for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS', 'NUMBA_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import pstats  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from cdpr_fk.kinetostatics import KinetostaticModel  # noqa: E402
from cdpr_fk.robot import load_robot, packaged_robot_path  # noqa: E402
from cdpr_fk.simulation import densify, simulate_path, spiral_path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from paper_spiral import machine  # noqa: E402  (CPU model, cores, Python, numpy)

RESULTS = Path(__file__).resolve().parent / 'results'
RATE_HZ = 1000
START_NS = 1_700_000_000 * 10**9
LINE = re.compile(r'(\d+) messages .* (\d+) poses, (\d+) covariances; .* ([\d.]+) s '
                  r'\(cpu ([\d.]+) s\)')


def encoder_positions(robot):
    """Encoder positions (N, m) of the dense spiral at 1 kHz, up and back down."""
    model = KinetostaticModel(robot)
    waypoints = densify(spiral_path(model, n=50), RATE_HZ, 0.25)
    truth = simulate_path(model, waypoints, rate_hz=RATE_HZ, check_stability=False)
    up = (truth.undeformed_lengths - robot.length_offset) / robot.length_per_unit
    return np.concatenate([up, up[-2:0:-1]])


def make_bag(path: Path, robot, positions, minutes: float) -> int:
    """Write ``minutes`` of 1 kHz JointStates (exact CDR, rosbags' writer); message count."""
    from cdpr_msgs_py.bag_writer import BagWriter
    from cdpr_msgs_py.fast_cdr import JointStateEncoder, Time
    count = int(round(minutes * 60 * RATE_HZ))
    encoder = JointStateEncoder(robot.joint_names, fields=('position',))
    msg = encoder.msg
    with BagWriter(path) as w:
        conn = w.add_topic('/cdpr/joint_states', 'sensor_msgs/msg/JointState')
        for k in range(count):
            t = START_NS + k * (10**9 // RATE_HZ)
            msg.header.stamp = Time(*divmod(t, 10**9))
            msg.position = positions[k % len(positions)]
            w.write(conn, t, encoder.encode())
    return count


def run_tool(bag: Path, out: Path, robot_path: str, *extra) -> dict:
    """Run cdpr_fk_batch in a subprocess; its loop times, counts and peak RSS (os.wait4)."""
    exe = Path(sys.executable).parent / 'cdpr_fk_batch'
    cmd = [str(exe), '--robot', robot_path, '--bag', str(bag), '--out', str(out),
           '--no-progress', *extra]
    with tempfile.TemporaryFile('w+') as stdout, tempfile.TemporaryFile('w+') as stderr:
        started = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=stdout, stderr=stderr, text=True)
        _, status, rusage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - started
        proc.returncode = os.waitstatus_to_exitcode(status)
        stdout.seek(0)
        stderr.seek(0)
        text, errors = stdout.read(), stderr.read()
    if proc.returncode != 0:
        raise RuntimeError(f'{" ".join(cmd)}: exit {proc.returncode}: {errors.strip()}')
    line = text.strip().splitlines()[-1]
    match = LINE.search(line)
    messages, poses, covariances = (int(match.group(k)) for k in (1, 2, 3))
    loop_wall, loop_cpu = float(match.group(4)), float(match.group(5))
    shutil.rmtree(out)
    return {'messages': messages, 'poses': poses, 'covariances': covariances,
            'loop_wall_s': loop_wall, 'loop_cpu_s': loop_cpu, 'process_wall_s': round(wall, 2),
            'process_cpu_s': round(rusage.ru_utime + rusage.ru_stime, 2),
            'joint_states_per_s_wall': messages / loop_wall,
            'joint_states_per_s_cpu': messages / loop_cpu,
            'peak_rss_mib': round(rusage.ru_maxrss / 1024.0, 1), 'line': line}


def _cpu_per_message(fn, count: int, repeats: int = 3, setup=None) -> float:
    """CPU us per message of ``fn()`` over ``count`` messages: the least of ``repeats``."""
    best = float('inf')
    for _ in range(repeats):
        if setup is not None:
            setup()
        t = time.process_time()
        fn()
        best = min(best, time.process_time() - t)
    return best / count * 1e6


def _fresh_processor(robot, covariance: bool, first):
    """fk_node's processor on plain outputs, its cold start done on ``first``."""
    from cdpr_fk.nodes.fk_processor import FkProcessor
    from cdpr_fk.tools.fk_batch import PlainOutputs
    processor = FkProcessor(robot)
    processor.estimator.warm_up()
    processor.want_covariance = covariance
    outputs = PlainOutputs(processor)
    processor.handle_joint_state(first)
    return processor, outputs


def breakdown(bag: Path, robot, count: int) -> dict:
    """CPU us per JointState of each stage of the batch on the first ``count`` messages."""
    from cdpr_msgs_py import bags, fast_cdr
    from cdpr_msgs_py.bag_writer import BagWriter
    out = {}

    def read():
        with bags.open_bag(bag) as b:
            for _, m in zip(range(count), b.messages()):
                pass
    out['read (bags, rosbags MCAP reader)'] = _cpu_per_message(read, count)
    with bags.open_bag(bag) as b:
        datas = [m.data for _, m in zip(range(count), b.messages())]
    decode = fast_cdr.JointStateDecoder().decode
    out['decode (fast_cdr)'] = _cpu_per_message(lambda: [decode(d) for d in datas], count)
    # a decoded message is valid until the next decode: one decoder per message here
    messages = [fast_cdr.JointStateDecoder().decode(d) for d in datas]
    state = {}
    for covariance in (False, True):
        def setup(covariance=covariance):
            state['p'], state['o'] = _fresh_processor(robot, covariance, messages[0])
        key = 'processor, with covariance' if covariance else 'processor, no covariance'
        out[key] = _cpu_per_message(
            lambda: [state['p'].handle_joint_state(m) for m in messages[1:]], count - 1,
            setup=setup)
    processor, outputs = state['p'], state['o']
    solver = processor.estimator.solver
    lengths = [robot.length_offset + robot.length_per_unit * np.asarray(m.position)
               for m in messages]
    out['bare solve (floor): solver.solve_into'] = _cpu_per_message(
        lambda: [solver.solve_into(la, None) for la in lengths[1:]], count - 1)

    def encode():
        for _ in range(count):
            pose = outputs.pose.encode()
            outputs.tensions.encode()
            outputs.covariance.encode(pose)
    out['encode 3 outputs (fast_cdr)'] = _cpu_per_message(encode, count)
    pose = outputs.pose.encode()
    tension = outputs.tensions.encode()
    cov = outputs.covariance.encode(pose)
    tmp = Path(tempfile.mkdtemp())

    def write():
        shutil.rmtree(tmp / 'bag', ignore_errors=True)
        with BagWriter(tmp / 'bag') as w:
            c = [w.add_topic(f'/t{k}', 'sensor_msgs/msg/JointState') for k in range(4)]
            for k, d in enumerate(datas):
                t = START_NS + k
                w.write(c[0], t, d)
                w.write(c[1], t, pose)
                w.write(c[2], t, tension)
                w.write(c[3], t, cov)
    out['write 4 messages (bag_writer, zstd chunks)'] = _cpu_per_message(write, count)
    shutil.rmtree(tmp)
    out.update(processor_parts(processor, messages, lengths))
    return {k: round(v, 2) for k, v in out.items()}


def processor_parts(processor, messages, lengths) -> dict:
    """CPU us per call of the pieces of fk_node's processor (one at a time, no cProfile)."""
    from cdpr_msgs_py import conversions as cv
    n = len(messages) - 1
    est = processor.estimator
    msg, la = messages[n // 2], lengths[n // 2]
    pos = processor.matcher.match(msg, 'position')[0]
    offset, per_unit = processor._offset, processor._per_unit
    stamp = msg.header.stamp
    cov = np.eye(6) * 1e-8
    parts = {
        '  match names, positions, NaN check': lambda: processor.matcher.match(msg, 'position'),
        '  lengths from positions': lambda: offset + per_unit * pos,
        '  check_undeformed_lengths': lambda: cv.check_undeformed_lengths(
            la, processor.cable_names),
        '  fill the pose message': lambda: cv.pose_to_pose_stamped(
            est.pose, stamp, out=processor.pose_msg),
        '  fill the tension message': lambda: cv.tensions_to_joint_state(
            processor.cable_names, est.tensions, est.elongated, stamp,
            out=processor.tension_msg),
        '  fill the covariance': lambda: cv.covariance_to_message(cov, processor.pose_cov_msg),
    }
    out = {}
    for name, fn in parts.items():
        out[name] = _cpu_per_message(lambda fn=fn: [fn() for _ in range(n)], n)
    est.want_covariance = False
    stamp_ns = cv.stamp_to_ns(stamp)
    out['  estimator.add_lengths, no covariance (solve included)'] = _cpu_per_message(
        lambda: [est.add_lengths(stamp_ns, x, None) for x in lengths[1:]], n)
    return out


def profile(bag: Path, robot_path: str, top: int = 15) -> str:
    """cProfile of the tool's run() on ``bag`` (covariance on): the top functions."""
    from cdpr_fk.tools import fk_batch
    tmp = Path(tempfile.mkdtemp())
    args = fk_batch.parse_args(['--robot', robot_path, '--bag', str(bag), '--out',
                                str(tmp / 'out'), '--no-progress'])
    prof = cProfile.Profile()
    prof.runcall(fk_batch.run, args)
    shutil.rmtree(tmp)
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats('tottime').print_stats(top)
    lines = text.getvalue().splitlines()
    start = next(i for i, line in enumerate(lines) if 'ncalls' in line)
    return '\n'.join(line.replace(str(Path.cwd()) + '/', '') for line in lines[start:] if line)


def _load() -> str:
    try:
        return ' '.join(Path('/proc/loadavg').read_text().split()[:3])
    except OSError:
        return 'unknown'


def markdown(res: dict) -> str:
    rows = ['| bag | JointStates | covariance | loop wall s | loop CPU s | JointStates/s (wall) '
            '| JointStates/s (CPU) | peak RSS MiB |', '|---|---|---|---|---|---|---|---|']
    for r in res['runs']:
        rows.append(f"| {r['minutes']:g} min | {r['messages']} | {r['covariance']} | "
                    f"{r['loop_wall_s']:.2f} | {r['loop_cpu_s']:.2f} | "
                    f"{r['joint_states_per_s_wall']:,.0f} | {r['joint_states_per_s_cpu']:,.0f} | "
                    f"{r['peak_rss_mib']:.1f} |")
    stages = ['| stage (first bag, CPU us per JointState, least of 3) | us |', '|---|---|']
    stages += [f"| {k.replace('  ', '&nbsp;&nbsp;')} | {v:.2f} |"
               for k, v in res['breakdown'].items()]
    b = res['breakdown']
    sum_cov = sum(v for k, v in b.items() if not k.startswith(' ') and 'floor' not in k
                  and k != 'processor, no covariance')
    return '\n'.join([
        '# cdpr_fk_batch throughput and memory', '',
        f"Command: `{res['command']}`  ", f"Machine: {res['machine']}; load average "
        f"{res['load_before']} before, {res['load_after']} after (other jobs share the cores: "
        'CPU-time rates are the ones to compare)', '',
        'Target: >= 50 000 JointStates/s (one core, static solve).', '',
        *rows, '',
        'Baseline and where the time goes (this process, one stage at a time, CPU time):', '',
        *stages, '',
        f'Sum of the stages with the covariance: {sum_cov:.1f} us = '
        f'{1e6 / sum_cov:,.0f} JointStates/s; the bare solve alone: '
        f"{1e6 / b['bare solve (floor): solver.solve_into']:,.0f} /s. Indented: the "
        "processor's pieces, per call.", '',
        'cProfile of the tool on the first bag (covariance on; cProfile slows Python calls):',
        '', '```', res['profile'], '```', ''])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--minutes', type=float, nargs='+', default=[1.0, 5.0])
    p.add_argument('--robot', default='craft_like_4c')
    p.add_argument('--profile-messages', type=int, default=20000)
    p.add_argument('--out', type=Path, default=RESULTS)
    args = p.parse_args(argv)
    robot_path = str(packaged_robot_path(args.robot))
    robot = load_robot(robot_path)
    res = {'command': 'python bench/fk_batch.py ' + ' '.join(argv or sys.argv[1:]),
           'machine': machine(), 'load_before': _load(), 'runs': []}
    work = Path(tempfile.mkdtemp(prefix='fk_batch_bench_'))
    try:
        positions = encoder_positions(robot)
        bag_paths = []
        for minutes in args.minutes:
            bag = work / f'spiral_{minutes:g}min'
            make_bag(bag, robot, positions, minutes)
            bag_paths.append(bag)
        for minutes, bag in zip(args.minutes, bag_paths):
            for covariance in (True, False):
                extra = () if covariance else ('--no-covariance',)
                r = run_tool(bag, work / 'out', robot_path, *extra)
                r.update(minutes=minutes, covariance='yes' if covariance else 'no')
                res['runs'].append(r)
                print(r['line'], f"peak RSS {r['peak_rss_mib']} MiB", flush=True)
        first = work / 'profile_bag'
        make_bag(first, robot, positions, args.profile_messages / 60 / RATE_HZ)
        res['breakdown'] = breakdown(first, robot, args.profile_messages)
        res['profile'] = profile(first, robot_path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    res['load_after'] = _load()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / 'fk_batch.json').write_text(json.dumps(res, indent=2) + '\n')
    text = markdown(res)
    (args.out / 'fk_batch.md').write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
