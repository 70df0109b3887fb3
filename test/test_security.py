"""Nothing magp_ros loads can run code, no shell command is built from input, and parameters
cannot be changed behind the node's back.

- Weights: safetensors only. A pickle (even one named .safetensors) is refused without being
  unpickled; tensors of the wrong name, shape or dtype are refused naming the tensor.
- Source scan (ast): no shell, no process spawning in the package, no pickle/eval-style loaders
  anywhere in magp_ros, msg_adapters or bench; the scanner is itself tested on bad code.
- magp_node's parameters are read-only: a set_parameters request from another process is
  refused with the reason, and the node keeps its values and keeps running.
"""

import ast
import json
import os
import pathlib
import pickle
import signal
import time

import pytest
import torch

from magp_ros import weights as W

ROOT = pathlib.Path(__file__).resolve().parent.parent
torch.set_num_threads(1)


# ---- weights ---------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def shipped():
    from safetensors import safe_open
    with safe_open(W.DEFAULT_WEIGHTS, framework='pt') as f:
        meta = f.metadata()
        state = {k: f.get_tensor(k) for k in f.keys()}
    return state, meta


def save(path, state, meta):
    from safetensors.torch import save_file
    save_file({k: v.contiguous() for k, v in state.items()}, str(path), metadata=meta)
    return str(path)


def test_shipped_weights_pass_the_checks():
    state, cfg, meta = W.load_state()
    assert state and cfg == json.loads(meta['config'])
    expected = W.expected_tensors(cfg)
    assert set(expected) == set(state)


def test_wrong_shape_is_refused_naming_the_tensor(tmp_path, shipped):
    state, meta = shipped
    name = next(k for k, v in state.items() if v.ndim == 2)
    bad = dict(state)
    bad[name] = state[name][:-1]
    path = save(tmp_path / 'bad_shape.safetensors', bad, meta)
    with pytest.raises(W.WeightsError) as e:
        W.load_state(path)
    want = list(state[name].shape)
    got = [want[0] - 1] + want[1:]
    assert f"tensor {name!r} is torch.float32 {got}, expected torch.float32 {want}" in str(e.value)


def test_wrong_dtype_is_refused_naming_the_tensor(tmp_path, shipped):
    state, meta = shipped
    name = sorted(state)[3]
    bad = dict(state)
    bad[name] = state[name].to(torch.float16)  # load_state_dict would silently cast it back
    path = save(tmp_path / 'bad_dtype.safetensors', bad, meta)
    with pytest.raises(W.WeightsError, match=rf"tensor '{name}' is torch.float16 .*, expected "
                                             r"torch.float32"):
        W.load_state(path)


def test_missing_and_extra_tensors_are_refused(tmp_path, shipped):
    state, meta = shipped
    gone = sorted(state)[0]
    bad = {k: v for k, v in state.items() if k != gone}
    bad['backdoor.weight'] = torch.zeros(3)
    path = save(tmp_path / 'keys.safetensors', bad, meta)
    with pytest.raises(W.WeightsError) as e:
        W.load_state(path)
    assert f"missing [{gone!r}]" in str(e.value) and "unexpected ['backdoor.weight']" in str(e.value)


@pytest.mark.parametrize('config, message', [
    ({'dim': 10**7}, 'is torch.float32'),     # a different model: shapes differ, nothing allocated
    ({'no_such_option': 1}, 'the model config in the metadata is unusable'),
    ({'dim': 'wide'}, 'the model config in the metadata is unusable'),
])
def test_config_in_the_metadata_is_checked(tmp_path, shipped, config, message):
    state, meta = shipped
    cfg = dict(json.loads(meta['config']), **config)
    path = save(tmp_path / 'cfg.safetensors', state, dict(meta, config=json.dumps(cfg)))
    with pytest.raises(W.WeightsError, match=message):
        W.load_state(path)


class _RunsCode:
    """Unpickling this creates the marker file: proof that code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, 'w'))


@pytest.mark.parametrize('writer', ['pickle', 'torch.save'])
def test_a_pickle_named_safetensors_is_never_unpickled(tmp_path, writer):
    marker = tmp_path / 'code_ran'
    path = tmp_path / 'magp.safetensors'
    payload = {'weight': _RunsCode(marker)}
    if writer == 'pickle':
        path.write_bytes(pickle.dumps(payload))
    else:
        torch.save(payload, path)
    with pytest.raises(W.WeightsError, match='pickle / torch.save file, which could run code'):
        W.load_state(str(path))
    from magp_ros.engine.reconstructor import Reconstructor
    with pytest.raises(W.WeightsError):
        Reconstructor(weights=str(path))
    assert not marker.exists()
    # The payload is real: unpickling it (what torch.load(weights_only=False) does) runs it.
    if writer == 'pickle':
        pickle.loads(path.read_bytes())
    else:  # (torch.load hands a *.safetensors name to safetensors: give it the .pt name)
        pt = path.with_suffix('.pt')
        pt.write_bytes(path.read_bytes())
        torch.load(pt, weights_only=False)
    assert marker.exists()


def test_garbage_file_is_refused(tmp_path):
    path = tmp_path / 'noise.safetensors'
    path.write_bytes(os.urandom(1000))
    with pytest.raises(W.WeightsError, match='not a safetensors file'):
        W.load_state(str(path))


# ---- source scan -----------------------------------------------------------------------------

PACKAGE_DIRS = ('magp_ros', 'msg_adapters')
SCANNED_DIRS = PACKAGE_DIRS + ('bench',)
SPAWN = ('subprocess.', 'os.system', 'os.popen', 'os.exec', 'os.spawn', 'os.posix_spawn',
         'pty.spawn', 'asyncio.create_subprocess')
UNSAFE_LOADERS = ('pickle.load', 'pickle.loads', 'pickle.Unpickler', 'marshal.load',
                  'marshal.loads', 'shelve.open', 'dill.load', 'dill.loads', 'yaml.unsafe_load',
                  'yaml.full_load', 'yaml.unsafe_load_all', 'jsonpickle.decode')


def _aliases(tree):
    """Local name -> dotted origin, from the module's imports."""
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out[a.asname or a.name.split('.')[0]] = a.name if a.asname else a.name.split('.')[0]
        elif isinstance(node, ast.ImportFrom) and node.module:
            for a in node.names:
                out[a.asname or a.name] = f'{node.module}.{a.name}'
    return out


def _dotted(expr, aliases):
    parts = []
    while isinstance(expr, ast.Attribute):
        parts.append(expr.attr)
        expr = expr.value
    if not isinstance(expr, ast.Name):
        return ''
    parts.append(aliases.get(expr.id, expr.id))
    return '.'.join(reversed(parts))


def _const(node, value):
    return isinstance(node, ast.Constant) and node.value is value


def scan(source, filename='<source>', package=True):
    """Findings ('file:line: what') for code that could run a shell, spawn processes (in the
    package), or load data by running code."""
    tree = ast.parse(source, filename)
    aliases = _aliases(tree)
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = _dotted(node.func, aliases)
        kw = {k.arg: k.value for k in node.keywords}
        where = f'{filename}:{node.lineno}'
        if 'shell' in kw and not _const(kw['shell'], False):
            found.append(f'{where}: {name}(shell=...)')
        if name in ('eval', 'exec', 'builtins.eval', 'builtins.exec'):
            found.append(f'{where}: {name}()')
        if package and name.startswith(SPAWN):
            found.append(f'{where}: {name}() starts a process')
        if not package and name.startswith(('os.system', 'os.popen')):
            found.append(f'{where}: {name}() runs a shell')
        if name.startswith(UNSAFE_LOADERS):
            found.append(f'{where}: {name}() can run code from the data')
        if name == 'torch.load' and not _const(kw.get('weights_only'), True):
            found.append(f'{where}: torch.load() without weights_only=True unpickles code')
        if name in ('numpy.load', 'np.load') and not _const(kw.get('allow_pickle', ast.Constant(False)), False):
            found.append(f'{where}: numpy.load(allow_pickle=...)')
        if name == 'yaml.load':
            loader = _dotted(kw.get('Loader', ast.Constant(None)), aliases)
            if not loader.endswith(('SafeLoader', 'CSafeLoader', 'BaseLoader')):
                found.append(f'{where}: yaml.load() without a safe Loader')
    return found


def test_scanner_finds_what_it_must():
    bad = '''
import os, subprocess as sp, pickle, yaml, torch
import numpy as np
from os import system as run_it
sp.run(f"convert {name}", shell=True)
sp.Popen(["ls"])
run_it("rm -rf " + path)
os.popen(cmd)
pickle.loads(blob)
torch.load(path)
torch.load(path, weights_only=False)
np.load(path, allow_pickle=True)
yaml.load(text, Loader=yaml.Loader)
eval(expr)
'''
    found = scan(bad, 'bad.py')
    for what in ('subprocess.run(shell', 'subprocess.run() starts', 'subprocess.Popen() starts',
                 'os.system() starts', 'os.popen', 'pickle.loads', 'torch.load() without',
                 'numpy.load(allow_pickle', 'yaml.load() without', 'eval()'):
        assert any(what in f for f in found), (what, found)
    assert sum('torch.load' in f for f in found) == 2
    assert len(found) == 11, found
    ok = '''
import subprocess, torch, yaml, numpy as np
torch.load(p, weights_only=True)
yaml.safe_load(t); yaml.load(t, Loader=yaml.SafeLoader)
np.load(p, allow_pickle=False); np.load(p)
subprocess.run([exe, "--role", "sub"], shell=False)
'''
    assert scan(ok, 'ok.py', package=False) == []
    assert scan(ok, 'ok.py', package=True) == ['ok.py:6: subprocess.run() starts a process']


def test_no_shell_no_spawning_no_code_loading_in_the_sources():
    found = []
    files = 0
    for d in SCANNED_DIRS:
        for path in sorted((ROOT / d).rglob('*.py')):
            files += 1
            found += scan(path.read_text(), str(path.relative_to(ROOT)), package=d in PACKAGE_DIRS)
    assert files > 20
    assert found == []


# ---- parameters: read-only once the node runs ------------------------------------------------

@pytest.fixture(scope='module')
def magp_node(magp_executable, ros_env, tmp_path_factory):
    from test_node_rig import NodeProcess
    log = tmp_path_factory.mktemp('security') / 'magp_node.log'
    proc = NodeProcess(magp_executable('magp_node'),
                       ['--ros-args', '-p', 'num_threads:=1', '-p', 'resolution:=32',
                        '-p', 'slop:=0.04'], ros_env, log)
    yield proc
    proc.stop(signal.SIGKILL)


@pytest.fixture(scope='module')
def client():
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f'magp_security_client_{os.getpid()}', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def call(client, srv_type, name, request, timeout=120.0):
    node, executor = client
    cli = node.create_client(srv_type, name)
    try:
        deadline = time.monotonic() + timeout
        while not cli.wait_for_service(timeout_sec=1.0):
            assert time.monotonic() < deadline, f'no service {name}'
        future = cli.call_async(request)
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        assert future.done(), f'{name}: no answer'
        return future.result()
    finally:
        node.destroy_client(cli)


def test_parameters_refuse_bad_values_at_runtime(magp_node, client):
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import (DescribeParameters, GetParameters, SetParameters,
                                    SetParametersAtomically)
    from rclpy.parameter import Parameter
    base = '/magp_node'

    def params(**values):
        return [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]

    # Out-of-range, wrong-type, read-only and unknown values: all refused, each with its
    # reason (the runtime-changeable ones and what they accept: test_node_runtime_params.py).
    req = SetParameters.Request(parameters=params(slop=-1.0, cloud_stride='many',
                                                  resolution=64, no_such_parameter=1))
    res = call(client, SetParameters, f'{base}/set_parameters', req)
    assert [r.successful for r in res.results] == [False] * 4, res.results
    assert res.results[0].reason.startswith('Parameter slop out of range'), res.results[0]
    assert res.results[1].reason.startswith('Wrong parameter type'), res.results[1].reason
    assert res.results[2].reason == 'Trying to set a read-only parameter: resolution.'
    # (rclpy's reason leaves the list empty: 'Invalid access to undeclared parameter(s): []')
    assert 'undeclared parameter' in res.results[3].reason, res.results[3].reason
    res = call(client, SetParametersAtomically, f'{base}/set_parameters_atomically',
               SetParametersAtomically.Request(parameters=params(weights='/tmp/other.safetensors')))
    assert not res.result.successful and 'read-only' in res.result.reason

    got = call(client, GetParameters, f'{base}/get_parameters',
               GetParameters.Request(names=['slop', 'max_rate', 'weights', 'cloud_stride']))
    assert [v.type for v in got.values] == [ParameterType.PARAMETER_DOUBLE] * 2 + [
        ParameterType.PARAMETER_STRING, ParameterType.PARAMETER_INTEGER]
    assert (got.values[0].double_value, got.values[1].double_value, got.values[2].string_value,
            got.values[3].integer_value) == (0.04, 0.0, '', 2)
    from magp_ros.params import RUNTIME_PARAMS, SPECS
    described = call(client, DescribeParameters, f'{base}/describe_parameters',
                     DescribeParameters.Request(names=[s.name for s in SPECS]))
    assert {d.name for d in described.descriptors if not d.read_only} == set(RUNTIME_PARAMS)
    assert magp_node.alive(), magp_node.log()
