#!/usr/bin/env python3
"""Run the bad-input properties (test/test_fuzz_*.py) with more examples and print the cases
tried per property and how each ended: the figures of the README's "Bad input" section.

    .venv/bin/python bench/fuzz_report.py [--examples N] [--only adapters|reconstructor|replay]

N is the adapters' examples per property (default 2000); the Reconstructor gets N/4 and the
replay N/10, as in the tests (whose default N is 200). A property that fails prints
hypothesis' minimal failing example and the script exits 1.
"""
import argparse
import importlib
import os
import sys
import time
import traceback

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)

MODULES = {'adapters': 'test_fuzz_adapters', 'reconstructor': 'test_fuzz_reconstructor',
           'replay': 'test_fuzz_replay'}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--examples', type=int, default=2000)
    ap.add_argument('--only', choices=sorted(MODULES), action='append')
    args = ap.parse_args(argv)
    os.environ['MAGP_FUZZ_EXAMPLES'] = str(args.examples)  # read when the modules load
    sys.path[:0] = [ROOT, os.path.join(ROOT, 'test')]
    import torch
    torch.set_num_threads(1)

    failed = 0
    rows = []
    for key in args.only or list(MODULES):
        mod = importlib.import_module(MODULES[key])
        for name in sorted(n for n in dir(mod) if n.startswith('test_')):
            fn = getattr(mod, name)
            if getattr(fn, 'pytestmark', None) or fn.__code__.co_argcount:
                continue  # parametrized / fixture-taking tests: not properties
            t0 = time.perf_counter()
            try:
                fn()
                status = 'ok'
            except Exception:  # noqa: BLE001 - report and go on with the next property
                traceback.print_exc()
                status, failed = 'FAILED', failed + 1
            wall = time.perf_counter() - t0
            for prop, outcomes in sorted(mod.CASES.items()):
                if prop in {r[1] for r in rows}:
                    continue
                rows.append((key, prop, sum(outcomes.values()), dict(outcomes), status, wall))
            print(f'{key}.{name}: {status} ({wall:.1f} s)', file=sys.stderr, flush=True)

    print(f'\nbad-input properties, {args.examples} examples per adapter property '
          f'(derandomized: the same cases every run)\n')
    print('| module | property | cases | outcomes | result |')
    print('| --- | --- | ---: | --- | --- |')
    total = 0
    for key, prop, n, outcomes, status, _ in rows:
        total += n
        text = ', '.join(f'{k} {v}' for k, v in sorted(outcomes.items()))
        print(f'| {key} | {prop} | {n} | {text} | {status} |')
    print(f'\n{total} cases in all; {failed} propert{"y" if failed == 1 else "ies"} failed')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
