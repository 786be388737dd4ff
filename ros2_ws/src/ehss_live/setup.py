from pathlib import Path

from setuptools import find_packages, setup

package_name = 'ehss_live'
web = Path(package_name) / 'web'
web_files: dict[str, list[str]] = {}
for f in sorted(web.rglob('*')):
    if f.is_file():
        web_files.setdefault(str(Path('share') / package_name / f.parent.relative_to(package_name)),
                             []).append(str(f))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        *web_files.items(),
    ],
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},  # colcon test runs test/ with pytest
    zip_safe=False,
    maintainer='ehss-hil developers',
    maintainer_email='dev@ehss-hil.invalid',
    description='Live view of an ehss-hil rig: Foxglove WebSocket bridge and dashboard page.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'bridge = ehss_live.bridge_node:main',
            'live_client = ehss_live.client:main',
        ],
    },
)
