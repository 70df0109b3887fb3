"""Shared test set-up: an isolated ROS graph and the installed executables.

- In-process tests import ``magp_ros`` / ``msg_adapters`` from the source tree
  (setup.cfg: ``pythonpath = .``).
- Executables are started as separate processes from the installed prefix,
  resolved the way ``ros2 run`` does, with the environment of a plain shell
  (no activated venv).  The prefix is the one AMENT_PREFIX_PATH gives for
  magp_ros (a colcon install space under ``colcon test``), else this
  interpreter's (the venv ``make`` installs into).  ``make test`` re-installs
  first; if the installed copy differs from the source tree the fixtures fail
  and say so instead of testing stale code.
- Each pytest session gets its own ROS_DOMAIN_ID (held by a lock file), so
  concurrent sessions on one machine, and any robot on the network, never see
  each other.  Set MAGP_TEST_ROS_DOMAIN_ID to force one.

Fixtures for other tests:
- ``ros_env``: dict, the environment to pass to any subprocess.
- ``magp_executable``: ``magp_executable('magp_node') -> path`` under
  ``<prefix>/lib/magp_ros``.
- ``start_executable``: ``start_executable('magp_node', *args) -> Popen``;
  output goes to ``proc.log_path`` (read with ``proc.read_log()``); the
  process gets SIGINT, then SIGKILL, at teardown.
"""

import base64
import fcntl
import hashlib
import importlib.metadata
import os
import pathlib
import signal
import subprocess
import sys
import sysconfig

import pytest

PACKAGE = 'magp_ros'
SOURCE_ROOT = pathlib.Path(__file__).resolve().parent.parent
SOURCE_PACKAGES = ('magp_ros', 'msg_adapters')


def _package_prefix():
    """Where magp_ros is installed: found through AMENT_PREFIX_PATH as `ros2 run` finds it
    (a colcon install space, or the venv when make exports it), else sys.prefix."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    except ImportError:
        return pathlib.Path(sys.prefix)
    try:
        return pathlib.Path(get_package_prefix(PACKAGE))
    except PackageNotFoundError:
        return pathlib.Path(sys.prefix)


PREFIX = _package_prefix()

_domain_lock = None


def _claim_domain_id():
    """Pick a ROS_DOMAIN_ID no other running test session holds."""
    global _domain_lock
    forced = os.environ.get('MAGP_TEST_ROS_DOMAIN_ID')
    if forced:
        return int(forced)
    lock_dir = pathlib.Path(os.environ.get('TMPDIR', '/tmp'))
    # Domains 1..100 are valid on every RMW with default ports.
    start = os.getpid() % 100
    for i in range(100):
        domain = 1 + (start + i) % 100
        try:
            f = open(lock_dir / f'magp_ros_test_domain_{domain}.lock', 'a')
        except OSError:  # e.g. another user's lock file
            continue
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _domain_lock = f  # held until this process exits
        return domain
    raise RuntimeError('all ROS domain ids 1..100 are held by other test sessions')


def _configure_ros_environment():
    # Done at import time so in-process rclpy and every subprocess agree.
    os.environ['ROS_DOMAIN_ID'] = str(_claim_domain_id())
    os.environ['RMW_IMPLEMENTATION'] = 'rmw_fastrtps_cpp'
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # Jazzy warns about (and then prefers) the deprecated variable.
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    os.environ.pop('ROS_STATIC_PEERS', None)
    paths = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if str(PREFIX) not in paths:
        paths.insert(0, str(PREFIX))
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(paths)


_configure_ros_environment()


def shell_environment():
    """Environment of a user's shell after `source`-ing ROS, no venv active."""
    env = dict(os.environ)
    venv_bin = str(PREFIX / 'bin')
    for name in ('VIRTUAL_ENV', 'PYTHONHOME', 'PYTHONPATH', 'LD_LIBRARY_PATH',
                 '_ROS_WHEELS_BOOTSTRAP_COMPLETE', 'PYTEST_CURRENT_TEST'):
        env.pop(name, None)
    env['PATH'] = os.pathsep.join(
        p for p in env.get('PATH', '/usr/bin:/bin').split(os.pathsep)
        if p and os.path.realpath(p) != os.path.realpath(venv_bin))
    env['PYTHONUNBUFFERED'] = '1'
    return env


class MultipleExecutables(RuntimeError):
    pass


def resolve_executable(package_name, executable_name):
    """Find an executable as `ros2 run` does; None if the package has none.

    ros2run: get_package_prefix() over AMENT_PREFIX_PATH, then walk
    <prefix>/lib/<package> (skipping dot-folders) for executable files whose
    name is exactly the one asked for; more than one is an error.
    """
    from ament_index_python.packages import get_package_prefix
    base = os.path.join(get_package_prefix(package_name), 'lib', package_name)
    found = []
    for dirpath, dirnames, filenames in os.walk(base):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith('.'))
        for filename in sorted(filenames):
            path = os.path.join(dirpath, filename)
            if filename == executable_name and os.access(path, os.X_OK):
                found.append(path)
    if len(found) > 1:
        raise MultipleExecutables(f'{executable_name}: {found}')
    return found[0] if found else None


def _record_hash(path):
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).digest()
    return base64.urlsafe_b64encode(digest).rstrip(b'=').decode()


def site_dirs():
    """The site-packages folders of PREFIX: pip's (this interpreter's scheme) and the
    lib/pythonX.Y/site-packages a colcon install space uses."""
    dirs = [sysconfig.get_paths(vars={'base': str(PREFIX), 'platbase': str(PREFIX)})['purelib']]
    dirs += sorted(str(p) for p in PREFIX.glob('lib/python3*/site-packages'))
    return [d for i, d in enumerate(dirs) if os.path.isdir(d) and d not in dirs[:i]]


def installed_distribution():
    """magp_ros's installed distribution under PREFIX, or None."""
    return next((d for d in importlib.metadata.distributions(path=site_dirs())
                 if d.metadata['Name'] == PACKAGE), None)


def stale_installed_files():
    """Source files whose installed copy is missing or differs (empty: fresh)."""
    dist = installed_distribution()
    if dist is None:
        return [f'{PACKAGE} is not installed in {site_dirs() or PREFIX}']
    # A wheel's RECORD has hashes; a colcon (setup.py install) egg-info lists files only.
    installed = {}
    for f in dist.files or []:
        path = pathlib.Path(f.locate()).resolve()
        try:
            rel = path.relative_to(pathlib.Path(dist.locate_file('')).resolve()).as_posix()
        except ValueError:
            continue
        installed[rel] = f.hash.value if f.hash else (
            _record_hash(path) if path.is_file() else None)
    stale = []
    for pkg in SOURCE_PACKAGES:
        for src in sorted((SOURCE_ROOT / pkg).rglob('*')):
            if '__pycache__' in src.parts or not src.is_file():
                continue
            rel = src.relative_to(SOURCE_ROOT).as_posix()
            if rel not in installed:
                if src.suffix != '.py':
                    continue  # not package data (e.g. a scratch file)
                # find_packages() skips folders without __init__.py.
                stale.append(f'{rel} not installed')
            elif installed[rel] != _record_hash(src):
                stale.append(f'{rel} differs')
    return stale


@pytest.fixture(scope='session')
def ros_env():
    return shell_environment()


@pytest.fixture(scope='session')
def installed_prefix_is_fresh():
    stale = stale_installed_files()
    if stale:
        pytest.fail(
            f'the installed {PACKAGE} in {PREFIX} does not match the source tree: '
            f'{", ".join(stale[:5])}{" ..." if len(stale) > 5 else ""}; '
            f'run `make test` (it re-installs) or `make install`; a folder '
            f'without __init__.py is not a package and is not installed',
            pytrace=False)


@pytest.fixture(scope='session')
def magp_executable(installed_prefix_is_fresh):
    def resolve(name):
        path = resolve_executable(PACKAGE, name)
        if path is None:
            pytest.fail(f'no executable {name!r} under <prefix>/lib/{PACKAGE} '
                        f'(AMENT_PREFIX_PATH={os.environ["AMENT_PREFIX_PATH"]})',
                        pytrace=False)
        return path
    return resolve


@pytest.fixture
def start_executable(magp_executable, ros_env, tmp_path):
    procs = []

    def start(name, *args, env=None, **popen_kwargs):
        log_path = tmp_path / f'{name}.{len(procs)}.log'
        log = open(log_path, 'wb')
        popen_kwargs.setdefault('stdout', log)
        popen_kwargs.setdefault('stderr', subprocess.STDOUT)
        proc = subprocess.Popen([magp_executable(name), *map(str, args)],
                                env=env if env is not None else ros_env,
                                **popen_kwargs)
        log.close()
        proc.log_path = log_path
        proc.read_log = lambda: log_path.read_text(errors='replace')
        procs.append(proc)
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
