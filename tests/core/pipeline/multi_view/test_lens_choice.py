"""The lens model chosen again from all views (core/pipeline/multi_view/lens_choice.py).

The scene: a Kannala–Brandt (f, k1) lens of 190 degrees whose best equisolid fit is 0.58 deg off its theta(r),
10 views on a turntable circle of 0.8 m through a box room, sigma = 0.5 px. The first pair, from 120 matches,
cannot tell the two apart and keeps equisolid; all views can."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.cameras.base import Camera
from core.cameras.registry import make_model
from core.errors import InputError
from core.pipeline.multi_view.lens_choice import added_parameters, choose_lens_model, ladder_rung
from core.pipeline.two_view.lens_choice import adjust_views, select_lens_model, start_camera
from core.scene.project import Reconstruction
from core.synthetic import box_room, turntable
from core.synthetic.matches import observe
from core.viewfield.precalibration import ViewField

VF = ViewField((400.0, 300.0), (300.0, 300.0), 0.0)
SIGMA = 0.5
V = 10


def true_lens() -> Camera:
    equisolid = Camera(make_model("equisolid"), [300.0 / (2 * math.sin(math.radians(95) / 2))], VF)
    kb, _ = start_camera(equisolid, "kannala_brandt", (2, 3, 4))
    p = kb.params.copy()
    p[1] += 0.005
    return kb.with_params(p)


def theta_error_deg(camera: Camera) -> float:
    r = np.linspace(0.0, 0.95 * VF.r_max, 60)
    return float(np.degrees(np.abs(camera.theta_of_r(r) - true_lens().theta_of_r(r)).max()))


@pytest.fixture(scope="module")
def scene():
    truth = true_lens()
    poses = turntable(V, 0.8, 36.0)
    points = box_room(seed=3, n_surface=1200, n_clutter=300).points
    o = observe(truth, poses, points, SIGMA, seed=4)
    # the first pair: 120 matches seen in views 0 and 1, the pose and points in the frame of view 0, |t| = 1
    both = np.flatnonzero(o.visible[0] & o.visible[1])[:120]
    R10 = poses[1].R @ poses[0].R.T
    t10 = poses[1].t - R10 @ poses[0].t
    scale = float(np.linalg.norm(t10))
    pair, _ = select_lens_model(truth, R10, t10 / scale, (points[both] @ poses[0].R.T + poses[0].t) / scale,
                                o.pixels[0, both], o.pixels[1, both])
    # every point seen twice or more, in every view that sees it: what the sequence adjusts
    idx = np.flatnonzero(o.visible.sum(axis=0) >= 2)
    obs = np.array([[v, k, *o.pixels[v, i]] for k, i in enumerate(idx) for v in range(V) if o.visible[v, i]])
    # the sequence's global adjustment of the pair's model over all views
    sequence = adjust_views(pair.label, pair.camera, (), poses, points[idx], obs, max_iterations=50,
                            loss_scale_px=2 * SIGMA, point_iterations=3)
    choice = choose_lens_model(Reconstruction(sequence.poses, np.ones(V, bool), sequence.points), obs,
                               sequence.camera, 2 * SIGMA, max_iterations=50, point_iterations=3)
    return pair, sequence, choice, obs


@pytest.mark.slow
def test_the_first_pairs_wrong_model_is_replaced_and_theta_comes_back_to_the_truth(scene):
    pair, sequence, choice, _ = scene
    _, equisolid_floor = start_camera(true_lens(), "equisolid")      # the best any equisolid lens can do
    assert pair.label == "equisolid"                                  # the premise: the pair alone is wrong
    assert sequence.camera.model.name == "equisolid"
    before, after = theta_error_deg(sequence.camera), theta_error_deg(choice.camera)
    assert before >= equisolid_floor > 0.5
    assert choice.changed and choice.label == "kannala_brandt(f, k1)"
    assert choice.camera.model.name == "kannala_brandt" and choice.frozen == (2, 3, 4)
    assert np.all(choice.camera.params[[2, 3, 4]] == 0.0)
    assert after < 0.5 * equisolid_floor                              # better than any equisolid lens could be
    assert len(choice.poses) == V and choice.points.shape == sequence.points.shape


@pytest.mark.slow
def test_the_criterions_numbers_are_recorded(scene):
    _, _, choice, obs = scene
    rec = choice.record
    assert rec["label"] == choice.label and rec["changed"] and rec["start"] == "equisolid"
    assert rec["views"] == V and 0.9 * len(obs) <= rec["observations"] <= len(obs)
    bic = rec["bic"]
    assert {"equisolid", "kannala_brandt(f, k1)", "kannala_brandt"} <= set(bic)
    assert min(bic, key=bic.get) == choice.label or choice.label not in rec["undetermined"]
    # the equisolid lens is refused by far more than one parameter's price ln(n) ~ 9
    assert bic["equisolid"] - bic[choice.label] > 3 * math.log(len(obs) * 2)
    assert rec["sigma_px"] == pytest.approx(SIGMA, rel=0.15)
    # each added coefficient's |value| / std, per rung that adds coefficients to a lower one of its model
    assert set(rec["added_sigmas"]["kannala_brandt"]) == {"k3", "k4"}
    assert rec["added_sigmas"]["equisolid"] == {}
    assert "kannala_brandt(f, k1)" in rec["message"] and "replaces the sequence's equisolid" in rec["message"]


def test_ladder_bookkeeping_and_bad_input():
    assert ladder_rung(true_lens()) == ("kannala_brandt(f, k1)", (2, 3, 4))
    full = true_lens().with_params(np.array([200.0, -0.03, 0.001, 0.0, 1e-5]))
    assert ladder_rung(full) == ("kannala_brandt", ())
    assert ladder_rung(Camera(make_model("fisheye_linear"), [0.005], VF)) is None
    assert added_parameters()["kannala_brandt(f, k1, k2)"] == (2,)
    assert added_parameters()["kannala_brandt"] == (3, 4)
    assert added_parameters()["kannala_brandt(f, k1)"] == ()
    rec = Reconstruction(turntable(3, 0.8, 36.0), np.ones(3, bool), np.zeros((4, 3)))
    with pytest.raises(InputError, match="observations must be finite"):
        choose_lens_model(rec, np.zeros((5, 3)), true_lens())
    with pytest.raises(InputError, match="points outside 0..3"):
        choose_lens_model(rec, np.array([[0, 7, 1.0, 1.0]]), true_lens())
    with pytest.raises(InputError, match="need one camera or 3 cameras"):
        choose_lens_model(rec, np.array([[0, 1, 1.0, 1.0]]), [true_lens()] * 2)
    mirror = Camera(make_model("paracatadioptric"), [150.0], VF)
    kept = choose_lens_model(rec, np.array([[0, 1, 1.0, 1.0]]), mirror)
    assert not kept.changed and kept.camera is mirror and "not a paracatadioptric camera" in kept.record["message"]
