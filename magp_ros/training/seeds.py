"""Scene seeds of every split, as disjoint ranges: no evaluated scene can be a training scene.

Seeds index the in-family generator (`magp_ros.training.synth.sample_views`); the
out-of-family generator has a range of its own. `assert_disjoint()` checks the table.
"""
from __future__ import annotations

from typing import NamedTuple


class SeedRange(NamedTuple):
    start: int
    stop: int          # exclusive
    use: str

    def __contains__(self, seed):
        return self.start <= seed < self.stop

    def seed(self, i):
        """The i-th seed of the range."""
        if not 0 <= i < self.stop - self.start:
            raise IndexError(f"index {i} outside the {self.use} range ({self.stop - self.start} seeds)")
        return self.start + i


# Training draws uniformly from TRAIN, less the carved-out PROBE_TEST (see `draw_train`).
TRAIN = SeedRange(0, 2 ** 31, "training scenes (MAGP network)")
MONO_TRAIN = SeedRange(20_000_000, 2_000_000_000, "training scenes (monocular shape prior), step-ordered")
PROBE_TRAIN = SeedRange(2_000_000_000, 2_100_000_000, "training scenes of the token probe heads")
PROBE_TEST = SeedRange(2_100_000_000, 2_101_000_000, "test scenes of the token probe")
# magp_eval's held-out scenes: test index i is seed TEST.start + i; the validation split (for
# choosing tuned values) and the 3-view rig scenes are further up the same family.
TEST = SeedRange(2 ** 32, 2 ** 32 + 1_000_000, "held-out test scenes (magp_eval)")
VALIDATION = SeedRange(2 ** 32 + 1_000_000, 2 ** 32 + 2_000_000, "validation scenes (tuning)")
RIG_TEST = SeedRange(2 ** 32 + 3_000_000, 2 ** 32 + 4_000_000, "held-out 3-view rig scenes (magp_eval)")
MEDIAN_BASELINE = SeedRange(2 ** 33, 2 ** 33 + 1_000_000, "scenes of the median-depth baseline")
OUT_OF_FAMILY = SeedRange(3 * 2 ** 32, 3 * 2 ** 32 + 1_000_000, "out-of-family generator's scenes")

EVALUATED = (PROBE_TEST, TEST, VALIDATION, RIG_TEST, MEDIAN_BASELINE, OUT_OF_FAMILY)


def draw_train(rng):
    """A training seed from TRAIN that no evaluated range holds (redrawn in the rare case)."""
    while True:
        seed = int(rng.integers(TRAIN.stop))
        if not any(seed in r for r in EVALUATED):
            return seed


def assert_disjoint():
    """The evaluated ranges overlap neither each other nor what training draws from (TRAIN,
    less what `draw_train` redraws; the shape prior's and the probe's training ranges)."""
    ranges = sorted(EVALUATED, key=lambda r: r.start)
    for a, b in zip(ranges, ranges[1:]):
        assert a.stop <= b.start, f"{a.use} and {b.use} overlap"
    for r in (MONO_TRAIN, PROBE_TRAIN):
        for e in EVALUATED:
            assert r.stop <= e.start or e.stop <= r.start, f"{r.use} and {e.use} overlap"
