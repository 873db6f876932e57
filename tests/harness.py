"""Topic-level test harness: isolated ROS environments and node subprocesses.

Every test that talks ROS gets its own ``ROS_DOMAIN_ID`` (reserved through
``domain_coordinator`` so parallel runs on one machine never share a domain),
discovery limited to localhost, and UDPv4 transport (shared memory between
short-lived processes is the known source of flaky matching here).
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator, Sequence

import domain_coordinator

REPO_ROOT = Path(__file__).resolve().parents[1]

#: replay_node arguments of a replay -> fk_node -> compare_node run: wait for the FK
#: input *and* the truth topics (names absent from a bag are ignored). Without them
#: a compare_node that starts after fk_node on a loaded machine misses the first messages.
REPLAY_WAIT_FOR_PIPELINE = ['-p', 'wait_for_topics:=[/cdpr/joint_states, /laser_tracker/pose, '
                            '/load_cells/tensions]']
# Not .resolve(): the venv's python is a symlink to the base interpreter.
VENV_BIN = Path(sys.executable).absolute().parent if (Path(sys.executable).parent / "fk_node").exists() \
    else REPO_ROOT / ".venv" / "bin"


@contextlib.contextmanager
def ros_environment() -> Iterator[dict]:
    """Yield an environment dict with a reserved, unique ROS domain.

    The same settings are applied to ``os.environ`` for the duration, so an
    in-process rclpy context (the test's own publisher/subscriber) uses them too.
    """
    # The body's exceptions are never thrown into domain_coordinator's
    # generator: its ``except OSError: pass`` would swallow e.g. a
    # FileNotFoundError and fail with "generator didn't stop after throw()".
    reservation = domain_coordinator.domain_id()
    domain = reservation.__enter__()
    try:
        overrides = {
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
            "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
            "PYTHONUNBUFFERED": "1",
        }
        saved = {k: os.environ.get(k) for k in overrides}
        os.environ.update(overrides)
        try:
            yield dict(os.environ)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    finally:
        reservation.__exit__(None, None, None)


def executable(name: str) -> str:
    """Path of a console script installed in the venv (``fk_node``, ...)."""
    path = VENV_BIN / name
    if not path.exists():
        raise FileNotFoundError(f"console script {name!r} not found in {VENV_BIN}; run `make test`")
    return str(path)


def start_node(name: str, args: Sequence[str] = (), env: dict | None = None,
               cwd: str | Path | None = None) -> subprocess.Popen:
    """Start a console-script node as a subprocess (stdout+stderr captured as text)."""
    return subprocess.Popen([executable(name), *args], env=env, cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop_node(proc: subprocess.Popen, timeout: float = 10.0) -> tuple[int, str]:
    """SIGINT the node, wait, and return (exit code, combined output)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return -9, out
    return proc.returncode, out


def wait_for(predicate, timeout: float, spin=None, interval: float = 0.01) -> bool:
    """Poll ``predicate`` (spinning ``spin()`` between polls) until true or timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if spin is not None:
            spin()
        if predicate():
            return True
        if spin is None:
            time.sleep(interval)
    return bool(predicate())


@contextlib.contextmanager
def ros_client(name: str = "test_client"):
    """An in-process rclpy node on its own context; yields ``(node, spin)``.

    Use inside ``ros_environment()`` (the domain is read at init). ``spin()``
    runs one executor iteration (10 ms timeout) and fits ``wait_for(spin=...)``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin(timeout: float = 0.01) -> None:
        executor.spin_once(timeout_sec=timeout)

    try:
        yield node, spin
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def write_unknown_type_mcap(path: Path) -> Path:
    """A valid MCAP whose only message type (alien_msgs/msg/Probe) is not installed."""
    from mcap.writer import Writer
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start('ros2', 'test')
        sid = w.register_schema('alien_msgs/msg/Probe', 'ros2msg', b'float64 x')
        cid = w.register_channel('/alien', 'cdr', sid)
        w.add_message(cid, log_time=1, data=b'\x00\x01\x00\x00' + bytes(8), publish_time=1)
        w.finish()
    return path


def write_rosbags_bag(path: Path, messages, storage: str = 'mcap', parts: int = 1) -> Path:
    """A bag directory written by the rosbags library (not our writer), split into ``parts``.

    ``messages``: (topic, type name, log time ns, CDR bytes) in log-time order.
    rosbags writes one storage file per bag, so a split bag is made of
    ``parts`` rosbags bags whose files are moved into ``path`` and listed
    in a metadata.yaml (rosbag2 version 9 layout) written here.
    """
    import yaml
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    suffix = '.mcap' if storage == 'mcap' else '.db3'
    size = -(-len(messages) // parts)
    chunks = [messages[i * size:(i + 1) * size] for i in range(parts)]
    path.mkdir(parents=True)
    files, topics = [], {}
    for i, chunk in enumerate(chunks):
        part_dir = path.parent / f'.{path.name}_part{i}'
        with Writer(part_dir, version=9, storage_plugin=plugin) as w:
            conns = {}
            for topic, type_name, t, data in chunk:
                if topic not in conns:
                    from rosbags.typesys import Stores, get_typestore
                    conns[topic] = w.add_connection(
                        topic, type_name, typestore=get_typestore(Stores.ROS2_JAZZY))
                w.write(conns[topic], t, data)
                entry = topics.setdefault(topic, [type_name, 0])
                entry[1] += 1
        name = f'{path.name}_{i}{suffix}'
        (part_dir / f'{part_dir.name}{suffix}').rename(path / name)
        files.append((name, chunk))
        import shutil
        shutil.rmtree(part_dir)
    start = messages[0][2]
    info = {
        'version': 9, 'storage_identifier': storage,
        'relative_file_paths': [f for f, _ in files],
        'duration': {'nanoseconds': messages[-1][2] - start},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': len(messages),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t, 'type': ty, 'serialization_format': 'cdr',
                                'offered_qos_profiles': [], 'type_description_hash': ''},
             'message_count': n} for t, (ty, n) in topics.items()],
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': f, 'starting_time': {'nanoseconds_since_epoch': c[0][2]},
                   'duration': {'nanoseconds': c[-1][2] - c[0][2]}, 'message_count': len(c)}
                  for f, c in files],
        'custom_data': {}, 'ros_distro': 'jazzy'}
    (path / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}))
    return path
