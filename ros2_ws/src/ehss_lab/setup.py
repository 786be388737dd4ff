from glob import glob

from setuptools import find_packages, setup

package_name = 'ehss_lab'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config/ros2_control', glob('config/ros2_control/*')),
        ('share/' + package_name + '/config', glob('config/*.xml')),   # the lab's Fast DDS profile
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer='ehss-hil developers',
    maintainer_email='dev@ehss-hil.invalid',
    description='The runtime of the ehss-hil tools and tests: contained ROS environment, domain '
                'reservation, managed processes, machine description, benchmark helpers, run '
                'orchestration and the reproduction pipeline.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [],
    },
)
