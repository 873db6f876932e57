"""
Stale numba caches: a module's cached kernels are dropped when a source they depend on changes.

numba keys a module's cache by that module's file only, so a kernel that
inlines a kernel of another module keeps the old machine code when only the
other module changes. Checked on a temporary package: with real numba
kernels in subprocesses (the stale value is reproduced without the check,
the new one with it), and on the file level (which edits drop what).
"""
import os
from pathlib import Path
import subprocess
import sys

from cdpr_fk import warmup

KERNEL_A = 'from numba import njit\n\nfrom .d import OFFSET\n\n\n@njit(cache=True)\ndef f():\n    return {}\n'
KERNEL_B = 'from numba import njit\n\nfrom .a import f\n\n\n@njit(cache=True)\ndef g():\n    return f() + 1\n'


def _package(root: Path, value: int = 1) -> Path:
    pkg = root / 'pkg'
    pkg.mkdir()
    (pkg / '__init__.py').write_text('')
    (pkg / 'a.py').write_text(KERNEL_A.format(value))
    (pkg / 'b.py').write_text(KERNEL_B)
    (pkg / 'c.py').write_text('UNUSED = 1\n')        # no kernel, imported by no kernel module
    (pkg / 'd.py').write_text('OFFSET = 0\n')        # no kernel, imported by one
    return pkg


def _fake_caches(cache_dir: Path) -> list[Path]:
    cache_dir.mkdir(parents=True, exist_ok=True)
    files = [cache_dir / 'a.f-6.py311.nbi', cache_dir / 'a.f-6.py311.1.nbc',
             cache_dir / 'b.g-6.py311.nbi', cache_dir / 'b.g-6.py311.1.nbc']
    for p in files:
        p.write_bytes(b'machine code')
    (cache_dir / 'a.cpython-311.pyc').write_bytes(b'bytecode')
    return files


def test_an_edited_kernel_source_drops_every_cached_kernel(tmp_path, monkeypatch):
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'user_cache'))
    pkg = _package(tmp_path)
    cache = pkg / '__pycache__'
    assert [p.name for p in warmup.kernel_source_modules(pkg)] == ['a.py', 'b.py', 'd.py']
    _fake_caches(cache)
    assert len(warmup.drop_stale_kernel_caches(pkg)) == 4        # no stamp yet: stale
    assert (cache / 'a.cpython-311.pyc').exists()
    files = _fake_caches(cache)
    assert warmup.drop_stale_kernel_caches(pkg) == []            # unchanged sources
    assert warmup.kernel_cache_missing(pkg) == []
    os.utime(pkg / 'a.py', (1.0, 1.0))                           # time stamp only: numba's
    (pkg / 'c.py').write_text('UNUSED = 2\n')                    # not a kernel dependency
    assert warmup.drop_stale_kernel_caches(pkg) == []
    (pkg / 'd.py').write_text('OFFSET = 1\n')                    # a constant a kernel reads
    assert warmup.kernel_cache_missing(pkg) == ['a.py', 'b.py']
    assert sorted(warmup.drop_stale_kernel_caches(pkg)) == sorted(files)
    files = _fake_caches(cache)
    (pkg / 'a.py').write_text(KERNEL_A.format(2))                # the callee of b's kernel
    assert sorted(warmup.drop_stale_kernel_caches(pkg)) == sorted(files)
    assert not any(p.exists() for p in files) and (cache / 'a.cpython-311.pyc').exists()
    files = _fake_caches(cache)
    (pkg / 'b.py').write_text(KERNEL_B + '\n')                   # only b depends on b
    assert sorted(warmup.drop_stale_kernel_caches(pkg)) == sorted(p for p in files
                                                             if p.name.startswith('b.'))
    # NUMBA_CACHE_DIR moves the cache: the directory numba derives from it is checked too
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'numba_cache'))
    moved = warmup.kernel_cache_dirs(pkg)[0]
    assert moved.parent == tmp_path / 'numba_cache' and moved.name.startswith('pkg_')
    files = _fake_caches(moved)
    assert sorted(warmup.drop_stale_kernel_caches(pkg)) == sorted(files)
    _fake_caches(moved)
    assert warmup.drop_stale_kernel_caches(pkg) == []


def test_a_fresh_install_gets_its_stamp_before_numba_writes(tmp_path, monkeypatch):
    """No __pycache__ yet (a fresh install): the stamp is written there first, so the caches
    numba writes next are current, not dropped by the next start."""
    monkeypatch.delenv('NUMBA_CACHE_DIR', raising=False)
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'user_cache'))
    pkg = _package(tmp_path)
    assert warmup.drop_stale_kernel_caches(pkg) == []
    assert (pkg / '__pycache__' / warmup.STAMP_NAME).exists()
    files = _fake_caches(pkg / '__pycache__')                     # numba compiles and writes
    assert warmup.drop_stale_kernel_caches(pkg) == [] and all(p.exists() for p in files)
    assert not (tmp_path / 'user_cache').exists()                 # the fallback is not created


RUN = r'''
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
if sys.argv[2] == 'check':
    from cdpr_fk.warmup import drop_stale_kernel_caches
    drop_stale_kernel_caches(Path(sys.argv[1]) / 'pkg')
from pkg.b import g
print(g())
'''


def _run(root: Path, check: bool) -> str:
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    done = subprocess.run([sys.executable, '-c', RUN, str(root), 'check' if check else 'plain'],
                          capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_real_numba_kernels_are_recompiled_after_a_callee_changed(tmp_path):
    pkg = _package(tmp_path)
    assert _run(tmp_path, check=False) == '2'                 # compiled, cached
    (pkg / 'a.py').write_text(KERNEL_A.format(10))
    # without the check numba keeps b's stale machine code: g() = old f() + 1 ...
    assert _run(tmp_path, check=False) == '2'
    # ... with it, the edit of a.py drops b's cache too
    assert _run(tmp_path, check=True) == '11'
