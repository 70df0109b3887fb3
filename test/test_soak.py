"""A short soak of magp_node over DDS: ``bench/soak.py --minutes 1`` (the 20-minute soak's
script, on small images and a small model input) must show no memory growth after the
warm-up, no growing queue, and every frame the camera process sent accounted for in the
node's /diagnostics: published, dropped (model busy), skipped (bad input), unmatched by the
synchroniser, still queued, or never delivered."""

import json
import os
import subprocess
import sys

import pytest

SOAK = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), 'bench',
                    'soak.py')
MINUTES, WARMUP_S, RATE = 1.0, 15.0, 15.0


@pytest.fixture(scope='module')
def soak(magp_executable, ros_env, tmp_path_factory):
    magp_executable('magp_node')  # the installed node is fresh (soak.py starts that one)
    out = tmp_path_factory.mktemp('soak') / 'soak.json'
    cmd = [sys.executable, SOAK, '--minutes', str(MINUTES), '--warmup', str(WARMUP_S),
           '--rate', str(RATE), '--size', '160x120', '--resolution', '64', '--sample', '1',
           '--json', str(out)]
    run = subprocess.run(cmd, env=ros_env, capture_output=True, text=True, timeout=1700)
    print(run.stdout[-4000:])  # the soak's own report (pytest -s)
    assert out.exists(), f'soak.py wrote no result (exit {run.returncode}):\n' \
                         f'{run.stdout[-3000:]}\n{run.stderr[-3000:]}'
    res = json.loads(out.read_text())
    res['stdout'] = run.stdout
    res['returncode'] = run.returncode
    res['stderr'] = run.stderr
    return res


pytestmark = pytest.mark.timeout(1800)  # the node may take minutes to load on a starved CPU


def test_the_soak_ran(soak):
    d = soak['details']
    sent = d['account']['images']['cam0']['sent']
    assert sent >= 0.5 * RATE * MINUTES * 60, d['camera_process']
    assert d['account']['sets']['published'] >= 10, d['account']
    assert len([s for s in d['samples'] if s['t'] >= WARMUP_S]) >= 20, len(d['samples'])


def test_rss_does_not_grow(soak):
    d = soak['details']
    assert d['rss_growth'] < 0.05, (d['rss_start_mb'], d['rss_end_mb'])


def test_queues_are_bounded_and_not_growing(soak):
    d = soak['details']
    assert not d['queues_over_bound'], (d['queues_over_bound'], d['queues_max'])
    assert not d['queues_growing'], (d['queues_mean_first_third'],
                                     d['queues_mean_last_third'])
    for q in d['samples']:
        assert all(v is not None for v in q['queues'].values()), q


def test_every_frame_is_accounted_for(soak):
    acct = soak['details']['account']
    sets = acct['sets']
    assert sets['unaccounted'] == 0, sets
    assert sets['in flight'] == 0, sets  # the node went idle before the final account
    for cam, row in acct['images'].items():
        assert row['unaccounted'] == 0, (cam, row)
        assert 0 <= row['not delivered (DDS)'] <= 0.01 * row['sent'], (cam, row)
    # What the node says it published is what a subscriber got.
    assert soak['details']['outputs_received'] == sets['published'], soak['details']


def test_node_exits_cleanly_and_soak_passes(soak):
    assert soak['details']['node_exit_code'] == 0, soak['details']['node_log_tail']
    assert soak['passed'] and soak['returncode'] == 0, (soak['checks'], soak['stdout'][-3000:],
                                                        soak['stderr'][-3000:])
