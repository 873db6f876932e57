"""
Compile the numba kernels once after an install: ``cdpr_fk_warmup``.

The per-message kernels are compiled by numba on their first call and
cached on disk next to the installed modules (``__pycache__/*.nbi``, ``*.nbc``).
A fresh install (``colcon build``, ``pip install``) has no cache, so the
first ``fk_node`` would spend ~20 s compiling before it subscribes. The
package's ``setup.py`` runs this at ``colcon build``/install time; the console
script does it on demand (e.g. after an install with
``CDPR_FK_SKIP_KERNELS=1``, or where the install tree was read-only then).

:func:`kernel_cache_missing` tells ``fk_node`` whether its start-up is about
to compile, so it can say so in its log instead of going silent.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
import re
import sys

#: A numba kernel cached on disk, as the modules declare it: ``@njit(cache=True...)``.
_CACHED_KERNEL = re.compile(r'^@(?:numba\.)?n?jit\([^)]*\bcache=True', re.MULTILINE)


def kernel_modules(package_dir: Path | None = None) -> list[Path]:
    """Return the modules of the package that define disk-cached numba kernels."""
    root = Path(package_dir) if package_dir is not None else Path(__file__).resolve().parent
    out = []
    for path in sorted(root.glob('*.py')):
        try:
            if _CACHED_KERNEL.search(path.read_text(encoding='utf-8')):
                out.append(path)
        except OSError:
            continue
    return out


def kernel_cache_missing(package_dir: Path | None = None) -> list[str] | None:
    """
    Return the kernel modules whose numba cache is absent or older than the source.

    An empty list means the next start loads cached machine code (< 1 s);
    ``None`` means it cannot be told (``NUMBA_CACHE_DIR`` moves the cache).
    The check is by file presence and modification time, as numba's own
    cache index is keyed by the source file's time stamp.
    """
    if os.environ.get('NUMBA_CACHE_DIR'):
        return None
    missing = []
    for module in kernel_modules(package_dir):
        index = list((module.parent / '__pycache__').glob(f'{module.stem}.*.nbi'))
        try:
            fresh = index and max(p.stat().st_mtime for p in index) >= module.stat().st_mtime
        except OSError:
            fresh = False
        if not fresh:
            missing.append(module.name)
    return missing


def main(argv=None) -> int:
    """Compile (or load) every kernel of the solve path; print where the cache is."""
    parser = argparse.ArgumentParser(
        prog='cdpr_fk_warmup',
        description='Compile the numba kernels of cdpr_fk into their on-disk cache (run once '
                    'after colcon build or pip install; takes ~20 s, < 1 s when cached).')
    parser.add_argument('--quiet', action='store_true', help='print nothing on success')
    args = parser.parse_args(argv)
    from .solvers import warm_up
    try:
        seconds = warm_up()
    except Exception as exc:  # one line, no traceback: e.g. numba missing or a read-only tree
        print(f'cdpr_fk_warmup: error: compiling the kernels failed: {type(exc).__name__}: {exc}',
              file=sys.stderr)
        return 1
    missing = kernel_cache_missing()
    if missing:
        print('cdpr_fk_warmup: warning: the kernels ran but their cache was not written next '
              f'to {Path(__file__).resolve().parent} ({", ".join(missing)}; read-only?): every '
              'fk_node start will compile them; set NUMBA_CACHE_DIR to a writable directory',
              file=sys.stderr)
        return 1
    if not args.quiet:
        print(f'cdpr_fk_warmup: numba kernels ready in {seconds:.1f} s '
              f'(cache: {Path(__file__).resolve().parent / "__pycache__"})')
    return 0


if __name__ == '__main__':
    sys.exit(main())
