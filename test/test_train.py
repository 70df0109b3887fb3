"""magp_train on a tiny configuration: steps run and learn, checkpoints resume, runs are
reproducible from their config, and exported weights load into the Reconstructor."""
import json
import os

import numpy as np
import torch
from safetensors.torch import load_file

from magp_ros.training.train import TrainConfig, load_config, train


def tiny(tmp_path, **kw):
    cfg = TrainConfig(seed=7, steps=4, batch=2, lr=1e-3, warmup=1, sizes=[[64, 48]], views=[2],
                      threads=1, workers=0, log_every=1, ckpt_every=2)
    for k, v in kw.items():
        setattr(cfg, k, v)
    return cfg


def test_steps_learn_checkpoint_and_resume(tmp_path):
    run = tmp_path / 'run'
    export = str(tmp_path / 'w.safetensors')
    model = train(tiny(tmp_path), str(run), stop_step=2, export=export)
    assert (run / 'last.pt').exists() and os.path.exists(export)
    first = {k: v.clone() for k, v in model.state_dict().items()}
    train(tiny(tmp_path), str(run), resume=str(run / 'last.pt'), export=export)
    log = [json.loads(line) for line in open(run / 'log.jsonl')]
    assert [r['step'] for r in log] == [1, 2, 3, 4]
    assert all(np.isfinite(r['loss']) for r in log)
    ck = torch.load(run / 'last.pt', map_location='cpu', weights_only=True)
    assert ck['step'] == 4
    # every part of the network gets gradients, the DPT head's channels-last path included
    for name in ('dpt_head.fuse2.0.weight', 'dpt_head.out.0.weight', 'aggregator', 'camera_head'):
        keys = [k for k in first if k.startswith(name)]
        assert keys and any(not torch.equal(first[k], ck['model'][k]) for k in keys), name


def test_a_run_is_reproducible_from_its_config_and_its_weights_load(tmp_path):
    a, b = str(tmp_path / 'a.safetensors'), str(tmp_path / 'b.safetensors')
    train(tiny(tmp_path), str(tmp_path / 'ra'), stop_step=2, export=a)
    train(tiny(tmp_path), str(tmp_path / 'rb'), stop_step=2, export=b)
    wa, wb = load_file(a), load_file(b)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    from magp_ros.engine.reconstructor import Reconstructor
    rec = Reconstructor(weights=a, num_threads=1)
    out = rec([np.full((48, 64, 3), 128, np.uint8)] * 2)
    assert out['depth'].shape == (2, 48, 64) and np.isfinite(out['depth']).all()


def test_shipped_training_configs_parse(tmp_path):
    here = os.path.join(os.path.dirname(__file__), '..', 'magp_ros', 'weights')
    for name in sorted(os.listdir(here)):
        if name.endswith('.yaml'):
            cfg = load_config(os.path.join(here, name))
            assert cfg.steps > 0 and cfg.sizes, name


def test_the_budget_anneals_the_schedule_and_the_device_is_checked(tmp_path, monkeypatch):
    """--anneal-by-budget ends the cosine at the time budget; a CUDA device torch lacks is a
    clear error, not a crash inside the first step."""
    import pytest
    from magp_ros.training import train as tr
    cfg = tiny(tmp_path, steps=1000, warmup=1)
    assert tr.lr_at(cfg, 10) == pytest.approx(cfg.lr * 0.5 * (1 + np.cos(np.pi * 0.01)))
    assert tr.lr_at(cfg, 10, progress=1.0) == 0.0
    import itertools
    clock = itertools.count(0.0, 30.0)      # every time.time() call: 30 s later
    monkeypatch.setattr(tr.time, 'time', lambda: next(clock))
    train(cfg, str(tmp_path / 'run'), budget_min=2.0, anneal_by_budget=True)
    log = [json.loads(line) for line in open(tmp_path / 'run' / 'log.jsonl')]
    assert len(log) < 10 and log[-1]['lr'] < 0.2 * cfg.lr   # stopped at 2 min, annealed
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match='no CUDA device'):
            train(tiny(tmp_path, device='cuda'), str(tmp_path / 'gpu'), stop_step=1)
    gpu = load_config(os.path.join(os.path.dirname(__file__), '..', 'magp_ros', 'weights',
                                   'train_gpu.yaml'))
    assert gpu.device == 'cuda' and gpu.workers > 1


def test_resume_from_a_missing_checkpoint_is_a_usage_error(tmp_path, capsys):
    """Both trainers: a --resume path that is not there stops before any work, with the path
    in the message (argparse's exit status 2), not a traceback from inside torch.load."""
    import pytest
    from magp_ros.training import train as tr
    from magp_ros.training import train_mono
    missing = str(tmp_path / 'nope' / 'last.pt')
    for main in (tr.main, train_mono.main):
        with pytest.raises(SystemExit) as e:
            main(['--out', str(tmp_path / 'run'), '--resume', missing])
        assert e.value.code == 2
        assert f'no checkpoint at {missing}' in capsys.readouterr().err
    assert not (tmp_path / 'run').exists()
