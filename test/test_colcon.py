"""magp_ros builds in a normal ROS 2 workspace: `colcon build` into a temporary workspace over
the pip ROS wheels (the underlay, as /opt/ros/jazzy would be), then from a shell that sourced
install/setup.sh: `ros2 run` finds lib/magp_ros/magp_node in the install space and it starts,
Python imports the install space's copy, and `colcon test` runs the package's tests against
the install space, not against this interpreter's prefix.

The workspace's src/magp_ros links to the files a checkout needs to build (doc/workspace.md).
"""

import os
import pathlib
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from conftest import PACKAGE, SOURCE_ROOT, shell_environment

COLCON = pathlib.Path(sys.prefix) / 'bin' / 'colcon'
SOURCES = ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'magp_ros', 'msg_adapters',
           'config', 'launch', 'test')


def run(cmd, env, cwd, timeout=120):
    done = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=timeout)
    assert done.returncode == 0, f'{cmd} exited {done.returncode}:\n{done.stdout[-4000:]}'
    return done.stdout


def sourced(env, ws):
    """The environment after `. install/setup.sh` in a POSIX shell."""
    out = run(['sh', '-c', '. ./install/setup.sh && env -0'], env, ws)
    return dict(kv.split('=', 1) for kv in out.split('\0') if '=' in kv)


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f'no {COLCON}: `make install` installs colcon-core and colcon-ros '
                    '(requirements.txt)', pytrace=False)
    ws = tmp_path_factory.mktemp('colcon_ws')
    src = ws / 'src' / PACKAGE
    src.mkdir(parents=True)
    for name in SOURCES:
        (src / name).symlink_to(SOURCE_ROOT / name)
    env = shell_environment()   # the underlay: AMENT_PREFIX_PATH has the ROS wheels' prefix
    out = run([str(COLCON), 'build', '--event-handlers', 'console_direct+'], env, ws)
    assert f'Finished <<< {PACKAGE}' in out, out
    return ws, sourced(env, ws)


def test_build_installs_an_ament_python_package(workspace):
    ws, _ = workspace
    prefix = ws / 'install' / PACKAGE
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE).is_file()
    manifest = ET.parse(prefix / 'share' / PACKAGE / 'package.xml').getroot()
    assert manifest.findtext('name') == PACKAGE
    for rel in ('config/magp.yaml', 'config/fastdds_shm.xml', 'config/rgbd_camera.yaml',
                'config/head_wrist.yaml', 'config/foxglove_layout.json',
                'launch/magp.launch.py'):
        assert (prefix / 'share' / PACKAGE / rel).read_bytes() == \
            (SOURCE_ROOT / rel).read_bytes(), rel


def test_sourced_install_space_resolves_and_starts_magp_node(workspace):
    ws, env = workspace
    prefix = ws / 'install' / PACKAGE
    assert env['AMENT_PREFIX_PATH'].split(os.pathsep)[0] == str(prefix)
    # Resolved as `ros2 run magp_ros magp_node` does, and conftest's prefix with it: a colcon
    # test run looks at the install space, not at the interpreter's sys.prefix.
    out = run([sys.executable, '-c',
               'import sys; sys.path.insert(0, sys.argv[1]); import conftest; '
               'print(conftest.resolve_executable("magp_ros", "magp_node")); '
               'print(conftest.PREFIX); import magp_ros.node; print(magp_ros.node.__file__)',
               str(SOURCE_ROOT / 'test')], env, '/')
    exe, conftest_prefix, module = out.split()[-3:]
    assert exe == str(prefix / 'lib' / PACKAGE / 'magp_node')
    assert conftest_prefix == str(prefix)
    assert pathlib.Path(module).is_relative_to(prefix / 'lib')   # the install space's copy
    out = run([exe, '--help'], env, '/')
    assert out.startswith('usage: magp_node'), out
    assert 'cloud_stride' in out


def test_colcon_test_runs_against_the_install_space(workspace):
    ws, env = workspace
    out = run([str(COLCON), 'test', '--event-handlers', 'console_direct+', '--pytest-args',
               'test/test_ros2run.py', '-k',
               'ament_index or config_files or lib_dir or console_scripts or magp_node'],
              env, ws, timeout=180)
    assert '5 passed' in out, out
    out = run([str(COLCON), 'test-result', '--all'], env, ws)
    assert 'Summary: 5 tests, 0 errors, 0 failures, 0 skipped' in out, out
