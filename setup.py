"""ament_python package: one Python package, robopocket_ros.

nodes/ and msg_adapters/ stay at the top of the repository and reach the package as
robopocket_ros/nodes and robopocket_ros/msg_adapters, two relative symlinks that the build
follows (a plain install copies their files, --symlink-install and pip -e link them).
"""

from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'robopocket_ros'
HERE = Path(__file__).resolve().parent


def _requirements(name: str = 'requirements.txt') -> list[str]:
    lines = (HERE / name).read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith('#')]


setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    package_data={PACKAGE: ['py.typed', 'web/static/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', sorted(glob('config/*.yaml') + glob('config/*.urdf')
                                           + glob('config/*.json'))),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=_requirements(),
    extras_require={'export': _requirements('requirements-export.txt')},
    zip_safe=True,
    maintainer='RoboPocket maintainers',
    maintainer_email='robopocket-maintainers@users.noreply.github.com',
    description='RoboPocket for ROS 2: phone-based closed-loop data collection and '
                'instant policy iteration.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'phone_bridge = robopocket_ros.nodes.phone_bridge:main',
            'validator = robopocket_ros.nodes.validator:main',
            'inference = robopocket_ros.nodes.inference:main',
            'trainer = robopocket_ros.nodes.trainer:main',
            'dataset_writer = robopocket_ros.nodes.dataset_writer:main',
            'bag_replay = robopocket_ros.nodes.bag_replay:main',
            'policy_runner = robopocket_ros.nodes.policy_runner:main',
            'sim_robot = robopocket_ros.nodes.sim_robot:main',
            'rig_aligner = robopocket_ros.nodes.rig_aligner:main',
            'robopocket = robopocket_ros.cli:main',
        ],
    },
)
