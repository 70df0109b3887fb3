"""Exit codes and messages of magp_replay."""
import sys

EXIT_OK, EXIT_DAMAGED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def say(*a):
    print(*a, flush=True)


def warn(*a):
    print(*a, file=sys.stderr, flush=True)
