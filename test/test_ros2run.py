"""`ros2 run magp_ros <exe>` works: index marker, manifest, lib/magp_ros/<exe>.

Executables are resolved exactly as ros2run resolves them and started as
separate processes from a plain-shell environment (no activated venv).
"""

import os
import pathlib
import subprocess
import xml.etree.ElementTree as ET

from conftest import PACKAGE, PREFIX, installed_distribution, resolve_executable, \
    shell_environment
import pytest

EXECUTABLES = {
    'magp_node': 'magp_ros.node:main',
    'magp_replay': 'magp_ros.replay.cli:main',
    'magp_train': 'magp_ros.training.train:main',
    'magp_train_mono': 'magp_ros.training.train_mono:main',
    'magp_eval': 'magp_ros.training.eval:main',
    'magp_policy_example': 'magp_ros.policy_example:main',
}


def test_package_is_in_the_ament_index():
    from ament_index_python.packages import get_package_prefix
    from ament_index_python.packages import get_package_share_directory
    prefix = get_package_prefix(PACKAGE)
    assert os.path.samefile(prefix, PREFIX)
    assert os.path.isfile(os.path.join(
        prefix, 'share', 'ament_index', 'resource_index', 'packages', PACKAGE))
    manifest = os.path.join(get_package_share_directory(PACKAGE), 'package.xml')
    root = ET.parse(manifest).getroot()
    assert root.get('format') == '3'
    assert root.findtext('name') == PACKAGE
    assert root.find('export').findtext('build_type') == 'ament_python'


def test_config_files_are_installed_to_share(installed_prefix_is_fresh):
    # The README points users at share/magp_ros/config for the params file and the
    # shared-memory DDS profile; a source checkout is not there on a robot.
    from ament_index_python.packages import get_package_share_directory
    share = pathlib.Path(get_package_share_directory(PACKAGE)) / 'config'
    for name in ('magp.yaml', 'fastdds_shm.xml'):
        assert (share / name).read_bytes() == (pathlib.Path(__file__).parents[1] / 'config' / name).read_bytes()


def test_console_scripts_are_the_documented_ones():
    dist = installed_distribution()
    scripts = {ep.name: ep.value for ep in dist.entry_points
               if ep.group == 'console_scripts'}
    assert scripts == EXECUTABLES


def test_lib_dir_holds_only_our_executables(installed_prefix_is_fresh):
    # ros2run walks the whole folder; anything else executable there would
    # show up in `ros2 pkg executables magp_ros`.
    lib = PREFIX / 'lib' / PACKAGE
    found = sorted(p.name for p in lib.rglob('*')
                   if p.is_file() and os.access(p, os.X_OK))
    assert found == sorted(EXECUTABLES)


@pytest.mark.parametrize('exe', sorted(EXECUTABLES))
def test_ros2run_resolves_and_starts(exe, installed_prefix_is_fresh):
    path = resolve_executable(PACKAGE, exe)
    assert path is not None, f'ros2 run would say: No executable found ({exe})'
    assert os.path.samefile(os.path.dirname(path), PREFIX / 'lib' / PACKAGE)

    env = shell_environment()
    assert 'VIRTUAL_ENV' not in env
    done = subprocess.run([path, '--help'], env=env, cwd='/',
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          timeout=180)
    out = done.stdout.decode(errors='replace')
    assert done.returncode == 0, f'{exe} --help exited {done.returncode}:\n{out}'
    assert 'usage' in out.lower(), out
    assert exe in out, out
