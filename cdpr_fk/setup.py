"""ament_python package cdpr_fk: the numerical core plus the ROS 2 nodes."""
from glob import glob

from setuptools import setup

package_name = 'cdpr_fk'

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
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='cdpr_fk maintainers',
    maintainer_email='cdpr_fk@example.com',
    description='Online forward kinematics for suspended cable-driven parallel robots (ROS 2 nodes).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'fk_node = cdpr_fk.nodes.fk_node:main',
            'replay_node = cdpr_fk.nodes.replay_node:main',
            'compare_node = cdpr_fk.nodes.compare_node:main',
            'cdpr_sim = cdpr_fk.nodes.sim_recording:main',
            'cdpr_calibrate = cdpr_fk.tools.calibrate:main',
        ],
    },
)
