from glob import glob

from setuptools import find_packages, setup

package_name = 'ehss_record'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},  # colcon test runs test/ with pytest
    zip_safe=True,
    maintainer='ehss-hil developers',
    maintainer_email='dev@ehss-hil.invalid',
    description='Recording of ehss-hil runs to rosbag2/MCAP, timed replay and re-simulation of bags.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = ehss_record.recorder_node:main',
            'replay = ehss_record.replay_node:main',
        ],
    },
)
