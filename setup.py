import glob
import os
import sys

from setuptools import find_packages
from setuptools import setup

package_name = 'magp_ros'
here = os.path.dirname(os.path.abspath(__file__))

# Every executable is a console script; `ros2 run magp_ros <exe>` looks for it
# under <prefix>/lib/magp_ros/.
executables = {
    'magp_node': 'magp_ros.node:main',
    'magp_replay': 'magp_ros.replay.cli:main',
    'magp_train': 'magp_ros.training.train:main',
    'magp_train_mono': 'magp_ros.training.train_mono:main',
    'magp_eval': 'magp_ros.training.eval:main',
    'magp_policy_example': 'magp_ros.policy_example:main',
}

data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
    ('share/' + package_name + '/config', sorted(glob.glob('config/*.yaml') + glob.glob('config/*.xml')
                                                 + glob.glob('config/*.json'))),
    ('share/' + package_name + '/launch', sorted(glob.glob('launch/*.launch.py'))),
]


def _pip_launchers():
    """Write <exe> launchers that exec <prefix>/bin/<exe>; return their paths.

    colcon runs `setup.py install|develop`, and setup.cfg then puts the console
    scripts themselves into <prefix>/lib/magp_ros, which is what ros2run wants.
    pip instead installs a wheel and always writes console scripts to
    <prefix>/bin, ignoring setup.cfg.  So only wheel builds (pip install .,
    pip install -e .) ship these launchers, as data files under
    lib/magp_ros; colcon builds never see them, so nothing collides with the
    scripts colcon installs there.
    """
    out_dir = os.path.join('build', 'pip_launchers')
    os.makedirs(os.path.join(here, out_dir), exist_ok=True)
    paths = []
    for exe in sorted(executables):
        rel = os.path.join(out_dir, exe)
        with open(os.path.join(here, rel), 'w') as f:
            f.write(
                '#!/bin/sh\n'
                '# Installed by pip as <prefix>/lib/magp_ros/%s so that\n'
                '# `ros2 run magp_ros %s` finds it; pip put the console script\n'
                '# itself (with its venv interpreter) in <prefix>/bin.\n'
                'here=$(dirname -- "$(readlink -f -- "$0")")\n'
                'exec "$here/../../bin/%s" "$@"\n' % (exe, exe, exe))
        os.chmod(os.path.join(here, rel), 0o755)
        paths.append(rel)
    return paths


if {'bdist_wheel', 'editable_wheel'} & set(sys.argv[1:]):
    data_files.append(('lib/' + package_name, _pip_launchers()))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(
        include=[package_name, package_name + '.*',
                 'msg_adapters', 'msg_adapters.*']),
    package_data={package_name: ['weights/*.safetensors', 'weights/*.md',
                                 'weights/*.json', 'weights/*.yaml']},
    data_files=data_files,
    zip_safe=False,
    maintainer='magp_ros maintainers',
    maintainer_email='magp-ros@example.com',
    description='Metric 3D geometry from multi-camera rigs for ROS 2 (MAGP).',
    license='Apache-2.0',
    extras_require={'test': ['pytest']},
    entry_points={
        'console_scripts': [
            '%s = %s' % (exe, target) for exe, target in executables.items()],
    },
)
