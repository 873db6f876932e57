"""ament_python package cdpr_msgs_py: message conversions, topic names, QoS, MCAP I/O."""
from setuptools import setup

package_name = 'cdpr_msgs_py'

setup(
    name=package_name,
    version='0.1.0',
    packages=[package_name],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='cdpr_fk maintainers',
    maintainer_email='cdpr_fk@example.com',
    description='numpy <-> ROS message conversions, topic names, QoS profiles and bags '
                'for cdpr_fk.',
    license='Apache-2.0',
    tests_require=['pytest'],
)
