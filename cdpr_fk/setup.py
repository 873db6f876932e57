"""ament_python package cdpr_fk: the numerical core plus the ROS 2 nodes."""
from glob import glob
import os
import subprocess
import sys

from setuptools import setup
from setuptools.command.install import install

package_name = 'cdpr_fk'


class InstallAndCompileKernels(install):
    """
    Install, then compile the numba kernels into the installed package's cache.

    This is what ``colcon build`` runs (setup.py install --prefix ...), so the
    first fk_node after a build loads machine code instead of compiling for
    ~20 s. Skipped when building a wheel (``--root``: the cache would stay in
    the build directory), with ``CDPR_FK_SKIP_KERNELS=1``, and, with a note,
    when it fails (the nodes then compile on their first start and say so;
    ``cdpr_fk_warmup`` does it later).
    """

    def run(self):
        super().run()
        if self.root or os.environ.get('CDPR_FK_SKIP_KERNELS'):
            return
        lib = os.path.abspath(self.install_lib)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [lib] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
        print('cdpr_fk: compiling the numba kernels into the install space (~20 s; '
              'CDPR_FK_SKIP_KERNELS=1 skips this)', flush=True)
        try:
            done = subprocess.run(
                [sys.executable, '-c', 'import sys; from cdpr_fk.warmup import main; '
                                       'sys.exit(main([]))'],
                cwd=lib, env=env, timeout=600, check=False)
            ok = done.returncode == 0
        except (OSError, subprocess.SubprocessError) as exc:
            print(f'cdpr_fk: {exc}', flush=True)
            ok = False
        if not ok:
            print('cdpr_fk: note: the kernels were not compiled now; run cdpr_fk_warmup after '
                  'the build, or the first fk_node start compiles them (~20 s)', flush=True)


setup(
    name=package_name,
    version='0.1.0',
    packages=['cdpr_fk', 'cdpr_fk.nodes', 'cdpr_fk.tools'],
    package_data={'cdpr_fk': ['robots/*.yaml']},
    include_package_data=True,
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        # parameter files, the RViz config and the Foxglove layout
        ('share/' + package_name + '/config',
         glob('config/*.yaml') + glob('config/*.rviz') + glob('config/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='cdpr_fk maintainers',
    maintainer_email='cdpr_fk@example.com',
    description='Online forward kinematics for suspended cable-driven parallel robots '
                '(ROS 2 nodes).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'fk_node = cdpr_fk.nodes.fk_node:main',
            'replay_node = cdpr_fk.nodes.replay_node:main',
            'compare_node = cdpr_fk.nodes.compare_node:main',
            'cdpr_sim = cdpr_fk.nodes.sim_recording:main',
            'cdpr_calibrate = cdpr_fk.tools.calibrate:main',
            'cdpr_fk_warmup = cdpr_fk.warmup:main',
            'cdpr_fk_batch = cdpr_fk.tools.fk_batch:main',
        ],
    },
    cmdclass={'install': InstallAndCompileKernels},
)
