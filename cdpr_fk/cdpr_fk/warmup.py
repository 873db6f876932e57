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

numba keys each module's cache by that module's source file only, so a
kernel that calls (and inlines) a kernel of another module keeps stale
machine code when only the other module changes. :func:`drop_stale_kernel_caches`
(run when the package is imported, before any kernel loads) keeps a stamp
with, per kernel module, a hash of its source and of the package modules it
imports (transitively), and deletes that module's cached kernels when it
differs.
"""
from __future__ import annotations

import argparse
import hashlib
import os
from pathlib import Path
import re
import sys

#: A numba kernel cached on disk, as the modules declare it: ``@njit(cache=True...)``.
_CACHED_KERNEL = re.compile(r'^@(?:numba\.)?n?jit\([^)]*\bcache=True', re.MULTILINE)
#: Any numba kernel (cached or not: an uncached one is inlined into cached callers too).
_ANY_KERNEL = re.compile(r'^\s*[^#\n]*\bn?jit\(', re.MULTILINE)
#: A relative import of a package module: ``from .name import``.
_RELATIVE_IMPORT = re.compile(r'^\s*from \.(\w+) import', re.MULTILINE)
#: Where the hash of the kernel sources of the cached machine code is kept, per cache directory.
STAMP_NAME = 'cdpr_fk_kernel_sources.txt'


def _package_dir(package_dir) -> Path:
    return Path(package_dir) if package_dir is not None else Path(__file__).resolve().parent


def kernel_modules(package_dir: Path | None = None) -> list[Path]:
    """Return the modules of the package that define disk-cached numba kernels."""
    root = _package_dir(package_dir)
    out = []
    for path in sorted(root.glob('*.py')):
        try:
            if _CACHED_KERNEL.search(path.read_text(encoding='utf-8')):
                out.append(path)
        except OSError:
            continue
    return out


def _sources(root: Path) -> dict[str, str]:
    out = {}
    for path in sorted(root.glob('*.py')):
        try:
            out[path.stem] = path.read_text(encoding='utf-8')
        except OSError:
            continue
    return out


def kernel_dependencies(package_dir: Path | None = None) -> dict[str, list[str]]:
    """
    Map each module that defines a numba kernel to the modules its machine code depends on.

    The module itself and every package module it imports, transitively
    (``from .name import``): a kernel inlines its callees and freezes the
    constants it reads. Names are module stems, sorted.
    """
    sources = _sources(_package_dir(package_dir))
    out = {}
    for name, text in sources.items():
        if not _ANY_KERNEL.search(text):
            continue
        todo, keep = [name], set()
        while todo:
            dep = todo.pop()
            if dep in keep or dep not in sources:
                continue
            keep.add(dep)
            todo.extend(_RELATIVE_IMPORT.findall(sources[dep]))
        out[name] = sorted(keep)
    return out


def kernel_source_modules(package_dir: Path | None = None) -> list[Path]:
    """Return every module some cached machine code depends on (:func:`kernel_dependencies`)."""
    root = _package_dir(package_dir)
    names = set().union(set(), *kernel_dependencies(root).values())
    return [root / f'{name}.py' for name in sorted(names)]


def kernel_source_hashes(package_dir: Path | None = None) -> dict[str, str]:
    """
    Return the SHA-256 (hex) of each kernel module's dependencies' sources.

    One entry per module of :func:`kernel_dependencies`: it changes exactly
    when the source of that module or of a module it depends on changes.
    """
    root = _package_dir(package_dir)
    sources = _sources(root)
    out = {}
    for name, deps in kernel_dependencies(root).items():
        digest = hashlib.sha256()
        for dep in deps:
            digest.update(f'{dep}.py\0'.encode() + sources[dep].encode('utf-8') + b'\0')
        out[name] = digest.hexdigest()
    return out


def _read_stamp(path: Path) -> dict[str, str]:
    try:
        return dict(line.split(' ', 1) for line in path.read_text(encoding='ascii').split('\n')
                    if ' ' in line)
    except (OSError, ValueError):
        return {}


def kernel_cache_dirs(package_dir: Path | None = None) -> list[Path]:
    """
    Return the directories numba may cache the package's kernels in, as numba chooses them.

    ``NUMBA_CACHE_DIR/<dir>_<sha1 of the package path>`` if that variable is
    set, the package's ``__pycache__``, and the user-wide fallback numba
    takes when ``__pycache__`` is not writable (``~/.cache/numba/...``).
    """
    root = _package_dir(package_dir).resolve()
    subpath = f'{root.name}_{hashlib.sha1(str(root).encode()).hexdigest()}'
    dirs = []
    if os.environ.get('NUMBA_CACHE_DIR'):
        dirs.append(Path(os.environ['NUMBA_CACHE_DIR']) / subpath)
    dirs.append(root / '__pycache__')
    user_cache = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'),
                                                                  '.cache')
    dirs.append(Path(user_cache) / 'numba' / subpath)
    return dirs


def drop_stale_kernel_caches(package_dir: Path | None = None) -> list[Path]:
    """
    Delete the cached kernels built from older sources; return the files deleted.

    Compares :func:`kernel_source_hashes` with the stamp in each of
    :func:`kernel_cache_dirs` (one line ``<module> <hash>`` per kernel
    module): for every module whose entry differs or is missing, its
    ``<module>.*.nbi`` / ``.nbc`` files there are deleted, so its kernels are
    compiled again from the current sources (numba itself only notices a
    change of the module's own file); then the stamp is rewritten. The
    directories numba writes to first are created (a fresh install has no
    ``__pycache__`` yet), the user-wide fallback only checked. Errors (a
    read-only tree) are ignored: numba then compiles in memory.
    """
    hashes = None
    removed = []
    dirs = kernel_cache_dirs(package_dir)
    for k, cache_dir in enumerate(dirs):
        if k < len(dirs) - 1:
            # where numba will write (NUMBA_CACHE_DIR's, __pycache__): a stamp now, so that
            # the caches it writes later are not taken for stale ones
            try:
                cache_dir.mkdir(parents=True, exist_ok=True)
            except OSError:
                pass
        if not cache_dir.is_dir():
            continue
        hashes = hashes or kernel_source_hashes(package_dir)
        stamp = cache_dir / STAMP_NAME
        old = _read_stamp(stamp)
        stale = [name for name, digest in hashes.items() if old.get(name) != digest]
        if not stale:
            continue
        for name in stale:
            for path in sorted(cache_dir.glob(f'{name}.*.nb[ic]')):
                try:
                    path.unlink()
                    removed.append(path)
                except OSError:
                    pass
        try:
            lines = [f'{name} {digest}\n' for name, digest in sorted(hashes.items())]
            stamp.write_text(''.join(lines), encoding='ascii')
        except OSError:
            pass
    return removed


def kernel_cache_missing(package_dir: Path | None = None) -> list[str] | None:
    """
    Return the kernel modules whose numba cache is absent or older than the source.

    An empty list means the next start loads cached machine code (< 1 s);
    ``None`` means it cannot be told (``NUMBA_CACHE_DIR`` moves the cache).
    A module counts as missing when its entry in the cache's stamp
    (:func:`drop_stale_kernel_caches`) is not that of the current sources,
    or when its cache files are absent or older than its source (numba's own
    cache index is keyed by the source file's time stamp).
    """
    if os.environ.get('NUMBA_CACHE_DIR'):
        return None
    root = _package_dir(package_dir)
    stamp = _read_stamp(root / '__pycache__' / STAMP_NAME)
    hashes = kernel_source_hashes(root)
    missing = []
    for module in kernel_modules(root):
        index = list((module.parent / '__pycache__').glob(f'{module.stem}.*.nbi'))
        try:
            fresh = index and max(p.stat().st_mtime for p in index) >= module.stat().st_mtime
        except OSError:
            fresh = False
        if not fresh or stamp.get(module.stem) != hashes.get(module.stem):
            missing.append(module.name)
    return missing


#: The cached kernels deleted when this module was imported (the package's modules with
#: kernels import it first, so that this runs before any kernel loads).
DROPPED_AT_IMPORT = drop_stale_kernel_caches()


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
