"""
Regenerate the bundled recordings into a scratch directory and check what is promised.

    .venv/bin/python tools/check_recordings.py                # every recording (make check-recordings)
    .venv/bin/python tools/check_recordings.py recordings/craft_like_4c_spiral.yaml
    .venv/bin/python tools/check_recordings.py --write-numerics   # after make recordings

The promise (docs/recordings.md): a recording regenerated from its sidecar's
command decodes, on any machine, to the same values as the committed file
within 1e-12 (every field of every message by topic and index, rosbags'
decoder; ``|a - b| <= 1e-12 max(1, |a|)``, integers and strings exactly), and
to the same bytes on a machine whose numerics match ``recordings/numerics.yaml``
(the OpenBLAS kernel OpenBLAS picks for the CPU, the CPU numba compiles for, and
the numpy, scipy and numba versions of the machine that made them). Which kernel differs is what makes the
bytes differ: the simulator's least-squares steps go through LAPACK, and
OpenBLAS chooses its kernels by CPU (``OPENBLAS_CORETYPE=Haswell`` on this
Intel Xeon reproduces an AMD EPYC's bytes-differ, values-agree case).

Exit 0 when every promised property holds, 1 otherwise (one line per recording).
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import shlex
import sys
import tempfile
from pathlib import Path

import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = REPO_ROOT / 'recordings'
NUMERICS_FILE = 'numerics.yaml'
TOLERANCE = 1e-12
_COMPANION = '_true_robot.yaml'
_CORENAME_SYMBOLS = ('openblas_get_corename', 'scipy_openblas_get_corename64_',
                     'scipy_openblas_get_corename', 'openblas_get_corename64_')


def openblas_cores() -> list[str]:
    """The kernel (core) names of every OpenBLAS loaded by numpy and scipy, e.g. ['SkylakeX']."""
    import numpy.linalg  # noqa: F401  (loads numpy's OpenBLAS)
    import scipy.linalg  # noqa: F401  (loads scipy's)
    cores = set()
    try:
        maps = Path('/proc/self/maps').read_text().splitlines()
    except OSError:
        return ['unknown']
    libraries = {line.split()[-1] for line in maps
                 if 'openblas' in line.lower() and '.so' in line.split()[-1]}
    for path in sorted(libraries):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _CORENAME_SYMBOLS:
            function = getattr(lib, name, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                cores.add(function().decode())
                break
    return sorted(cores) or ['unknown']


def machine_numerics() -> dict:
    """
    What decides the last bits of a regenerated recording on this machine.

    The OpenBLAS kernels changed the bytes when forced to another CPU's; the CPU
    numba compiles for did not (NUMBA_CPU_NAME=generic) for the recordings of
    2026-12, but a kernel built with fastmath could: it is kept in, so bytes are
    promised only where both match.
    """
    import os

    import llvmlite.binding
    import numba
    import numpy
    import scipy
    return {'openblas_cores': openblas_cores(),
            'numba_cpu': os.environ.get('NUMBA_CPU_NAME') or llvmlite.binding.get_host_cpu_name(),
            'numpy': numpy.__version__, 'scipy': scipy.__version__, 'numba': numba.__version__}


def recorded_numerics(recordings: Path = RECORDINGS) -> dict | None:
    path = recordings / NUMERICS_FILE
    if not path.is_file():
        return None
    data = yaml.safe_load(path.read_text()) or {}
    return {k: data.get(k) for k in ('openblas_cores', 'numba_cpu', 'numpy', 'scipy', 'numba')}


def write_numerics(recordings: Path = RECORDINGS) -> Path:
    path = recordings / NUMERICS_FILE
    path.write_text(
        '# The machine numerics the bundled recordings were made with (tools/check_recordings.py\n'
        '# --write-numerics, run by `make recordings`). Regenerated here, they give the same\n'
        '# bytes; anywhere, the same decoded values within 1e-12 (docs/recordings.md).\n'
        + yaml.safe_dump(machine_numerics(), sort_keys=False, default_flow_style=None))
    return path


def sidecars(recordings: Path = RECORDINGS) -> list[Path]:
    """Every sidecar with a generator command (not the true-robot files, not numerics.yaml)."""
    return [p for p in sorted(recordings.glob('*.yaml'))
            if not p.name.endswith(_COMPANION) and p.name != NUMERICS_FILE]


def regenerate_into(sidecar: Path, out_dir: Path) -> tuple[Path, dict, dict]:
    """
    Re-run a sidecar's command with ``--out`` moved into ``out_dir`` (same file name).

    Runs from the repository root (the commands name their inputs relative to it).
    Returns (the regenerated .mcap, the sidecar dict expected, the one written).
    """
    from cdpr_fk.nodes import sim_recording
    side = yaml.safe_load(Path(sidecar).read_text())
    argv = shlex.split(side['generator']['command'])
    out = Path(out_dir).resolve() / Path(argv[argv.index('--out') + 1]).name
    argv[argv.index('--out') + 1] = str(out)
    expected = dict(side, generator=dict(side['generator'], command=shlex.join(argv)))
    moved = out.with_suffix('.yaml')
    moved.write_text(yaml.safe_dump(expected))
    with contextlib.chdir(REPO_ROOT):
        code = sim_recording.main(['--regenerate', str(moved)])
    if code != 0:
        raise RuntimeError(f'{sidecar}: cdpr_sim exited {code}')
    return out, expected, yaml.safe_load(moved.read_text())


def check(sidecar: Path, out_dir: Path, bytes_promised: bool,
          tolerance: float = TOLERANCE) -> list[str]:
    """Regenerate one recording and return what breaks the promise (empty: kept)."""
    from cdpr_msgs_py.bag_compare import compare_bags, compare_values
    original = Path(sidecar).with_suffix('.mcap')
    out, expected_side, written_side = regenerate_into(sidecar, out_dir)
    problems = []
    values = compare_bags(original, out, tolerance)
    problems += values.differences
    side = compare_values(expected_side, written_side, tolerance, 'sidecar')
    problems += side.differences
    companion = original.with_name(original.stem + _COMPANION)
    if companion.is_file():
        true_robot = compare_values(yaml.safe_load(companion.read_text()),
                                    yaml.safe_load(out.with_name(companion.name).read_text()),
                                    tolerance, companion.name)
        problems += true_robot.differences
    same_bytes = out.read_bytes() == original.read_bytes()
    if bytes_promised and not same_bytes:
        problems.append(f'{original.name}: bytes differ on a machine whose numerics match '
                        f'{NUMERICS_FILE} (values: largest difference {values.largest:.3g})')
    print(f'{original.name}: {values.messages} messages, values '
          f'{"equal" if not values.count else f"DIFFER at {values.count} value(s)"} within '
          f'{tolerance:g} (largest scaled difference {values.largest:.3g}'
          f'{" at " + values.largest_at if values.largest_at else ""}), bytes '
          f'{"equal" if same_bytes else "differ"}'
          f'{"" if bytes_promised else " (not promised on this machine)"}', flush=True)
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    ap.add_argument('sidecars', nargs='*', type=Path, help='default: every recording')
    ap.add_argument('--out', type=Path, default=None, help='scratch directory (default temp)')
    ap.add_argument('--write-numerics', action='store_true',
                    help=f'write recordings/{NUMERICS_FILE} from this machine and exit')
    args = ap.parse_args(argv)
    if args.write_numerics:
        print(f'wrote {write_numerics()}')
        return 0
    here, made = machine_numerics(), recorded_numerics()
    promised = here == made
    print(f'this machine: {here}; recordings made with: {made}; same bytes '
          f'{"promised" if promised else "not promised (values within 1e-12 are)"}')
    failed = []
    with tempfile.TemporaryDirectory(prefix='cdpr_recordings_') as tmp:
        out_dir = args.out or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        for sidecar in args.sidecars or sidecars():
            problems = check(sidecar, out_dir, promised)
            for line in problems:
                print(f'  {line}')
            if problems:
                failed.append(sidecar.name)
    if failed:
        print(f'promise broken for: {", ".join(failed)}')
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
