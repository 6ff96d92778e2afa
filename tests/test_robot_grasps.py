"""Grasps from every side (a side grasp turns a box upside down), named failures, placing by contact."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pydrake")

from box_clouds import box_view

from fliptosee.robot.config import PlannerConfig
from fliptosee.robot.grasps import (
    NO_ANTIPODAL_PAIR,
    TABLE_AT_PICK,
    grasp_quality,
    antipodal_grasps,
    gripper_above_table,
    hull_centroid,
    cloud_hull,
)
from fliptosee.robot.planning import NO_IK, NO_PATH, TABLE_AT_PLACE, failure_reason, placement_motion

BOX = (0.16, 0.12, 0.09)   # m, lying flat on its 16 x 12 face: 9 cm tall, so a side grasp clears the table


def _turns_upside_down(g, cloud, limit_deg):
    """Some yaw of the upside-down placement keeps g's approach within the limit and the gripper
    above the table at the place (what RegraspPlanner.check asks of a grasp)."""
    for yaw in np.deg2rad(np.arange(0, 360, 15)):
        X_rel = placement_motion(cloud, np.array([0.0, 0.0, 1.0]), yaw, np.array([0.65, 0.0]), 0.003)
        if (-(X_rel[:3, :3] @ g.approach_W)[2] >= np.cos(np.deg2rad(limit_deg)) - 1e-9
                and gripper_above_table(X_rel @ g.X_WT, g.opening)):
            return True
    return False


def test_the_sampler_returns_side_grasps_on_a_box_lying_flat_and_one_turns_it_upside_down():
    cloud, normals = box_view(BOX)
    search = antipodal_grasps(cloud, normals, np.random.default_rng(0), max_grasps=48, approach_limit_deg=100.0)
    assert search.grasps and search.failure == ""
    approaches = np.array([g.approach_W for g in search.grasps])
    side = [g for g, a in zip(search.grasps, approaches) if abs(a[2]) < 0.05]   # horizontal (within 3 deg)
    assert side, "no side grasp"
    for g in search.grasps:
        # Contacts on opposite faces of the box, across its width or length.
        c = g.contacts_W - [0.65, 0.0, BOX[2] / 2]
        closing = np.abs(g.X_WT[:3, 1])
        k = int(np.argmax(closing))
        assert closing[k] > 0.99 and k < 2                  # closing along x or y, never vertical
        assert g.width == pytest.approx(BOX[k], abs=2e-3)   # 2 mm: contacts are sampled points
        assert np.allclose(np.abs(c[:, k]), BOX[k] / 2, atol=2e-3)
        assert gripper_above_table(g.X_WT, g.opening)
        assert 0.0 <= g.score <= 3.0
    assert any(_turns_upside_down(g, cloud, 100.0) for g in side)
    # Top-down grasps alone (the old 60 deg cone) cannot: after the turn they would come from below.
    top = antipodal_grasps(cloud, normals, np.random.default_rng(0), max_grasps=48, approach_limit_deg=60.0)
    assert top.grasps and not any(_turns_upside_down(g, cloud, 60.0) for g in top.grasps)


def test_antipodal_grasps_names_the_constraint_that_left_no_grasp():
    # A 30 cm cube: every opposite face pair is wider than the 160 mm stroke.
    cloud, normals = box_view((0.30, 0.30, 0.30))
    assert antipodal_grasps(cloud, normals, np.random.default_rng(0)).failure == NO_ANTIPODAL_PAIR
    # A 30 x 30 x 1.5 cm plate: only its thickness fits, closing vertically, so the approach is
    # horizontal and the RG6 housing (71 mm across) would need the TCP 4 cm up: into the table.
    cloud, normals = box_view((0.30, 0.30, 0.015))
    search = antipodal_grasps(cloud, normals, np.random.default_rng(0))
    assert search.pairs > 0 and search.failure == TABLE_AT_PICK


def test_grasp_quality_terms_and_the_hull_centroid():
    # Exit normal along the closing axis, axis through the COM, both pads on the object: 3.
    assert grasp_quality(1.0, 0.0, 0.1, 1.0) == pytest.approx(3.0)
    # On the friction cone's edge (mu = 0.3), axis one radius off the COM, no pad contact: 0.
    assert grasp_quality(np.cos(np.arctan(0.3)), 0.1, 0.1, 0.0) == pytest.approx(0.0)
    cloud, _ = box_view(BOX)
    np.testing.assert_allclose(hull_centroid(cloud_hull(cloud, "test")), [0.65, 0.0, BOX[2] / 2], atol=1e-3)


def test_failure_reason_is_the_most_frequent_constraint_with_its_stages():
    assert failure_reason([]) == (TABLE_AT_PLACE, TABLE_AT_PLACE)
    failures = [(NO_IK, "place"), (NO_PATH, "lift->preplace"), (NO_IK, "pregrasp"), (NO_IK, "place")]
    assert failure_reason(failures) == (NO_IK, f"{NO_IK} (place x2, pregrasp x1)")


def test_approach_limit_beyond_120_deg_is_refused():
    with pytest.raises(ValueError, match="approach_limit_deg"):
        PlannerConfig(approach_limit_deg=150.0)


def test_placing_by_contact_leaves_the_block_on_the_predicted_face(tmp_path):
    """The tiny demo's one regrasp in simulation: the face is lowered to a few mm, released, and
    the block rests on the proposed face."""
    from fliptosee.config import load_config
    from fliptosee.robot.config import DemoConfig
    from fliptosee.robot.demo import run

    tiny = Path(__file__).resolve().parents[1] / "configs" / "demo_tiny.yaml"
    result = run(load_config(DemoConfig, tiny, [f"out_dir={tmp_path}", "registration=simulator"]), progress=False)
    step = result.steps[1]
    assert step.chosen is not None, step.executed
    # 3 mm planned gap + up to 5 mm of hull error in the unseen underside, never below the table.
    assert 0.0 <= step.release_gap_mm <= 8.0, step.release_gap_mm
    assert step.settled_as_predicted is True and step.settle_error_deg <= 10.0
    assert step.rest_error_deg <= 10.0
