"""The Reconstructor names its case and stages from the inputs given, returns a typed result,
and refuses bad input with an InputError naming the view at fault."""
import numpy as np
import pytest

from magp_ros.engine.errors import InputError
from magp_ros.engine.plan import Case, Plan, Reconstruction
from magp_ros.training.synth import sample_views


def _poses(baseline, side_by_side):
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, 3] = (baseline, 0, 0) if side_by_side else (baseline, 0, 0.5)
    if not side_by_side:
        c, s = np.cos(0.5), np.sin(0.5)
        T1[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    return [T0, T1]


K = [np.array([[200.0, 0, 160], [0, 200, 120], [0, 0, 1]])] * 2
D = [np.ones((4, 4), np.float32)] * 2


@pytest.mark.parametrize("T, depth, case", [
    (None, D, Case.RGBD),
    (_poses(0.1, True), [None, None], Case.POSED_STEREO),
    (_poses(1.0, False), [None, None], Case.POSED_RGB),
    ([np.eye(4), None], [None, None], Case.PARTLY_POSED),
    (None, [D[0], None], Case.PARTLY_POSED),
    (None, [None, None], Case.IMAGES_ONLY),
])
def test_the_case_follows_from_the_given_inputs(T, depth, case):
    plan = Plan.from_inputs(K, T or [None, None], depth)
    assert plan.case == case
    assert plan.stages[0] == "metric_unit" and plan.stages[-1] == "tokens"
    assert "network" in plan.stages


def test_stages_follow_the_case_and_the_options():
    posed = Plan.from_inputs(K, _poses(1.0, False), [None, None])
    assert "rig_depth" in posed.stages and "match_poses" not in posed.stages
    images = Plan.from_inputs([None, None], [None, None], [None, None])
    assert "rig_depth" not in images.stages
    assert {"match_poses", "second_pass", "images_only_scale"} <= set(images.stages)
    rgbd = Plan.from_inputs(K, [None, None], D)
    assert "shape_prior" not in rgbd.stages and "compose" not in rgbd.stages
    bare = Plan.from_inputs([None, None], [None, None], [None, None], triangulate=False,
                            relpose=False, mono=False, points=False)
    assert bare.stages == ("metric_unit", "network", "metres", "scale_evidence", "tokens")


@pytest.fixture(scope="module")
def rec():
    from magp_ros.engine.reconstructor import Reconstructor
    return Reconstructor(num_threads=1)


def test_the_result_is_typed_and_reads_as_a_mapping(rec):
    s = sample_views(11, 2, 64, 48, "tabletop")
    out = rec(list(s["rgb"]), K=list(s["K"]), cam_to_world=list(s["cam_to_world"]))
    assert isinstance(out, Reconstruction)
    assert out.plan.case == Case.POSED_RGB or out.plan.case == Case.POSED_STEREO
    assert out["depth"] is out.depth and out.depth.shape == (2, 48, 64)
    assert set(out.stages) <= set(out.plan.stages) and out.stages[-1] == "tokens"
    np.testing.assert_array_equal(out.cam_to_world, s["cam_to_world"])     # given: as given


def test_a_bad_view_is_named_by_the_error_not_its_text(rec):
    s = sample_views(12, 3, 32, 24, "tabletop")
    T = list(s["cam_to_world"])
    T[2] = T[2].copy()
    T[2][3, 3] = 2.0
    with pytest.raises(InputError) as e:
        rec(list(s["rgb"]), cam_to_world=T)
    assert e.value.view == 2
    with pytest.raises(InputError) as e:
        rec([])
    assert e.value.view is None


def test_scale_reliable_says_which_views_rest_on_metric_evidence(rec):
    from magp_ros.engine.tuning import TUNING

    unsure = 1.0 / (1.0 - TUNING.prior_accuracy)
    s = sample_views(4, 2, 96, 72, "tabletop")
    rgbd = rec(list(s["rgb"]), K=list(s["K"]), depth=list(s["depth"]))
    assert rgbd.scale_reliable.tolist() == [True, True]
    assert [e.source for e in rgbd.scale_evidence] == ["depth", "depth"]
    # images alone carry no scale: every view says so, and its confidence is capped
    alone = rec(list(s["rgb"]))
    assert not alone.scale_reliable.any()
    assert alone.confidence.max() <= unsure * (1 + 1e-6)
    # one depth camera beside an RGB camera without pose: only the depth view is metric
    mixed = rec(list(s["rgb"]), K=list(s["K"]), depth=[s["depth"][0], None])
    assert mixed.scale_reliable.tolist() == [True, False]


def test_scale_evidence_counts_samples_and_their_reach():
    from magp_ros.engine.plan import ScaleEvidence
    from magp_ros.engine.tuning import TUNING

    d = np.full((100, 100), np.nan, np.float32)
    d[:10, :10] = 1.0                                  # 100 samples in one corner
    corner = ScaleEvidence.of_samples(d, TUNING.samples_reach[1])
    assert corner.samples == 100 and corner.reach < 0.1
    assert not corner.supports_scale(TUNING)
    d[::4, ::4] = 1.0                                  # spread over the whole view
    spread = ScaleEvidence.of_samples(d, TUNING.samples_reach[1])
    assert spread.samples >= TUNING.scale_min_samples and spread.reach == 1.0
    assert spread.supports_scale(TUNING)
    assert not ScaleEvidence.of_samples(np.full((8, 8), np.nan), 0.15).supports_scale(TUNING)


def test_an_unreliable_view_keeps_its_ranking_below_a_scale_free_shape():
    from magp_ros.engine.confidence import unreliable_confidence
    from magp_ros.engine.tuning import TUNING

    c = np.array([[1.0, 1.5, 3.0, 50.0]], np.float32)
    u = unreliable_confidence(c)
    assert np.all(np.diff(u[0]) > 0)                                   # the same order
    assert u[0, 0] == 1.0 and np.all(1 - 1 / u <= TUNING.prior_accuracy + 1e-6)
