"""The splits' scene seeds are disjoint by construction, and every tool draws from its own."""
import numpy as np

from magp_ros.training import eval as ev
from magp_ros.training import probe, seeds, train_mono


def test_ranges_are_disjoint():
    seeds.assert_disjoint()


def test_training_draws_never_land_in_an_evaluated_range():
    # a generator whose draws all fall into evaluated ranges at first: draw_train redraws
    class Scripted:
        def __init__(self, values):
            self.values = list(values)

        def integers(self, hi):
            return self.values.pop(0)

    rng = Scripted([seeds.PROBE_TEST.start, seeds.PROBE_TEST.start + 5, 123])
    assert seeds.draw_train(rng) == 123
    rng = np.random.default_rng(0)
    drawn = [seeds.draw_train(rng) for _ in range(2000)]
    assert all(s in seeds.TRAIN and not any(s in r for r in seeds.EVALUATED) for s in drawn)


def test_tools_use_the_table():
    assert ev.HELDOUT_SEED_BASE == seeds.TEST.start
    assert ev.MEDIAN_SEED_BASE == seeds.MEDIAN_BASELINE.start
    assert ev.HELDOUT_SEED_BASE + ev.RIG_INDEX_BASE == seeds.RIG_TEST.start
    assert probe.TRAIN_SEED0 in seeds.PROBE_TRAIN and probe.TEST_SEED0 in seeds.PROBE_TEST
    assert train_mono.TRAIN_SEED0 in seeds.MONO_TRAIN


def test_range_index_is_bounded():
    assert seeds.TEST.seed(0) == seeds.TEST.start
    try:
        seeds.TEST.seed(seeds.TEST.stop - seeds.TEST.start)
    except IndexError as exc:
        assert "held-out" in str(exc)
    else:
        raise AssertionError("an index past the range was accepted")
