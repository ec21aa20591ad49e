"""ament_python build of mkm_ros: console scripts land in lib/mkm_ros so `ros2 run` finds them."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'mkm_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['data/nhtsa_v10146/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='mkm_ros developers',
    maintainer_email='maintainers@mkm-ros.org',
    description='Multiple Kelvin Model crash-test bench for ROS 2: simulate, fit with PSO, '
                'log to MCAP, diagnose.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'simulator = mkm_ros.nodes.simulator:main',
            'optimizer = mkm_ros.nodes.optimizer:main',
            'logger = mkm_ros.nodes.logger:main',
            'replay = mkm_ros.nodes.replay:main',
            'bench = mkm_ros.nodes.bench:main',
            'mkm = mkm_ros.cli.main:main',
        ],
    },
)
