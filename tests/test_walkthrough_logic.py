"""The Qt-free walkthrough (app/walkthrough.py) over the core's table of steps: the same matches, options and
seed give the calibration of ``omnisfm autocalibrate`` (parameters to 1e-9) for every family on the samples and on
a new project of a real fisheye2 pair; stale flags; one inlier rule (the flags shown are residual <= threshold of
the step); the step results survive a save and reopen of the project."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from app.walkthrough import Walkthrough, WalkthroughError, apply_outcome, pair_input
from core.io.ocamcalib import read_ocamcalib
from core.io.project import import_images, load_project, new_project, save_project
from core.jobs import NULL_REPORTER
from core.pipeline.two_view.autocalibrate import TwoViewOptions, autocalibrate_images, autocalibrate_two_view
from tests.cli_helpers import REPO, assert_same_as_cli, autocalibrate_json
from tests.gui.walkthrough_samples import SAMPLE

SAMPLES = REPO / "sample_projects"


@pytest.fixture(scope="module")
def project():
    return load_project(SAMPLE)


def run(walk, upto=None):
    """Run the runnable steps in order (up to index ``upto``), as Run all does."""
    for k in walk.runnable():
        if upto is not None and k > upto:
            break
        walk.accept(k, walk.job(k)(reporter=NULL_REPORTER))


def walk_of(project, family):
    walk = Walkthrough(family)
    walk.set_input(pair_input(project, 0, 1))
    return walk


def final(walk):
    return walk.outcomes[walk.index("statistics")].context.result


def assert_same_calibration(a, b):
    assert a.camera.model.name == b.camera.model.name
    np.testing.assert_allclose(a.camera.params, b.camera.params, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.R, b.R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.t, b.t, rtol=0, atol=1e-9)
    assert np.array_equal(a.inlier_mask, b.inlier_mask)


@pytest.mark.parametrize("sample, family", [("fisheye190_room", "fisheye"), ("paracatadioptric_room", "paracatadioptric"),
                                            ("paracatadioptric_room", "hyperbolic")])
def test_run_all_gives_the_calibration_of_the_command_line(sample, family, tmp_path):
    """The walkthrough on a sample project and ``omnisfm autocalibrate --matches MATCHES.json`` (the same matches,
    view field and field of view as the project's) with the same camera and seed: the same calibration."""
    walk = walk_of(load_project(SAMPLES / sample), family)
    run(walk)
    assert_same_as_cli(final(walk), autocalibrate_json("--matches", SAMPLES / sample / "MATCHES.json",
                                                       "--camera", family))


def test_auto_on_the_walk_sample_and_one_step_at_a_time(project, tmp_path):
    """``auto`` (three families and the GRIC choice) on a pair of the walk sample equals the driver; running the
    steps again one at a time after a rerun of an early step changes nothing."""
    walk_project = load_project(SAMPLES / "fisheye_room_walk")
    walk = walk_of(walk_project, "auto")
    run(walk, walk.index("statistics"))
    inp = walk.input
    cli = autocalibrate_two_view(inp.matches, inp.image_size, inp.view_fields[0], inp.view_fields[1], inp.fov_deg,
                                 "auto", 0, options=TwoViewOptions(sigma_px=0.5))
    first = final(walk)
    assert_same_calibration(first, cli)
    assert walk.outcomes[walk.index("family_choice")].result.numbers["gric"].keys() == set(cli.gric)
    k = walk.index("linear")
    walk.accept(k, walk.job(k)(reporter=NULL_REPORTER))
    assert walk.status(k + 1) == "stale"
    for m in walk.runnable():
        if k < m <= walk.index("statistics"):
            walk.accept(m, walk.job(m)(reporter=NULL_REPORTER))
    assert_same_calibration(final(walk), first)


def test_a_step_needs_the_earlier_ones_and_rerunning_makes_later_ones_stale(project):
    walk = walk_of(project, "fisheye")
    with pytest.raises(WalkthroughError, match="earlier steps"):
        walk.job(2)
    run(walk, 3)
    assert [walk.status(k) for k in range(5)] == ["done"] * 4 + ["not run"]
    walk.accept(2, walk.job(2)(reporter=NULL_REPORTER))
    assert [walk.status(k) for k in range(5)] == ["done"] * 3 + ["stale", "not run"]
    assert walk.first_needed() == 3
    # the noise-free true matches of the sample: nearly every match is an inlier of eq. 16
    assert walk.outcomes[3].result.inlier_mask.sum() >= 0.9 * 600


def test_an_option_makes_the_steps_that_read_it_stale(project):
    walk = walk_of(project, "fisheye")
    run(walk, 3)
    walk.set_option_values(3, {"steps.pep_max_iterations": 5})      # read from the one-parameter linear step on
    assert [walk.status(k) for k in range(4)] == ["done"] * 3 + ["stale"]
    walk.set_option_values(2, {"sigma_px": 0.8})                     # the zero-parameter step reads the noise
    assert walk.status(2) == "stale" and walk.status(1) == "done"
    with pytest.raises(WalkthroughError, match="sigma_px"):
        walk.set_option_values(2, {"sigma_px": -1.0})


def test_changing_family_keeps_the_shared_steps(project):
    walk = walk_of(project, "fisheye")
    run(walk, 4)
    kept = walk.outcomes[:4]
    walk.set_family("paracatadioptric")
    assert [s.key for s in walk.specs][4] == "para"
    assert [o.result for o in walk.outcomes[:4]] == [o.result for o in kept] and walk.outcomes[4] is None


def test_one_inlier_rule_and_the_threshold_in_pixels(project, tmp_path):
    """Every estimation step shows the flags it set: an inlier is a match whose residual (the one the step
    classified by, px) is at most the step's threshold, the threshold its core record gives (px); the influence
    check only removes inliers. The threshold scales with the pixel-noise option."""
    folder = tmp_path / "room"
    from tests.gui.walkthrough_samples import copy_sample

    copy_sample(folder)                                        # noisy matches with 20 % outliers
    walk = walk_of(load_project(folder), "fisheye")
    run(walk)
    for out in walk.outcomes:
        r = None if out is None else out.result
        if r is None or r.inlier_mask is None or r.residuals_px is None or r.key == "influence":
            continue
        below = r.residuals_px <= r.threshold_px * (1 + 1e-12)
        assert np.array_equal(r.inlier_mask, below), r.key
        assert 0 < r.inlier_mask.sum() < len(r.inlier_mask), r.key
    influence = walk.outcomes[walk.index("influence")].result
    assert not np.any(influence.inlier_mask & ~(influence.residuals_px <= influence.threshold_px * (1 + 1e-12)))
    zero = walk.outcomes[walk.index("zero")]
    assert zero.result.threshold_px == pytest.approx(zero.context.state.steps[-1]["threshold_px"])
    assert zero.result.threshold_px >= walk.options.steps.inlier_sigmas * walk.options.sigma_px - 1e-9
    assert f"{zero.result.threshold_px:.2f} px" in zero.result.message


def test_step_results_survive_save_and_reopen(project, tmp_path):
    folder = tmp_path / "room"
    shutil.copytree(SAMPLE, folder)
    p = load_project(folder)
    walk = walk_of(p, "fisheye")
    run(walk)
    for out in walk.outcomes:
        if out is not None:                   # the steps that do not apply to a fish-eye pair did not run
            p, _ = apply_outcome(p, walk.input, out, walk.results(), walk.family)
    save_project(p, folder)
    again = Walkthrough("fisheye")
    again.restore(load_project(folder))
    assert [again.status(k) for k in range(len(again))] == [walk.status(k) for k in range(len(walk))]
    for a, b in zip(walk.outcomes, again.outcomes):
        if a is None:
            assert b is None
            continue
        ra, rb = a.result, b.result
        assert (ra.key, ra.message, ra.model, ra.params, ra.std, ra.threshold_px, ra.warnings, ra.numbers) == \
            (rb.key, rb.message, rb.model, rb.params, rb.std, rb.threshold_px, rb.warnings, rb.numbers)
        for name in ("inlier_mask", "residuals_px", "theta_of_r"):
            x, y = getattr(ra, name), getattr(rb, name)
            assert (x is None and y is None) or np.array_equal(x, y, equal_nan=True), (ra.key, name)
        assert b.context is None               # shown as saved; running a later step runs them again
    assert again.first_needed() == 0


def test_version_1_projects_still_open(tmp_path):
    folder = tmp_path / "old"
    shutil.copytree(SAMPLE, folder)
    doc = json.loads((folder / "project.json").read_text())
    doc["format_version"] = 1
    doc.pop("walkthrough", None)
    (folder / "project.json").write_text(json.dumps(doc))
    p = load_project(folder)
    assert p.walkthrough == () and len(p.points) > 0


@pytest.mark.slow
def test_new_project_of_a_real_pair_reaches_the_command_line(shared_data, tmp_path):
    """fisheye2 8-15 as a new two-image project: Run all (view field detected, SIFT matching, the hierarchy, the
    lens-model choice, the influence check, guided matching with refinement, the second calibration) gives
    autocalibrate_images' calibration with its default pixel noise for images (1 px), and theta(r) within 1.5 deg
    of OCamCalib at every inlier pixel."""
    data = shared_data / "omni" / "ocamcalib_fisheye2"
    paths = import_images(tmp_path, [data / "Fisheye2_8.jpg", data / "Fisheye2_15.jpg"])
    walk = walk_of(new_project(tmp_path, paths), "fisheye")
    run(walk)
    res = walk.outcomes[walk.index("second")].context.result
    from core.io.images import read_image

    cli = autocalibrate_images(read_image(paths[0]), read_image(paths[1]), camera="fisheye",
                               options=TwoViewOptions(sigma_px=1.0))
    assert_same_calibration(res, cli)
    assert res.inlier_mask.sum() >= 300 and res.steps[0]["name"].startswith("guided matching")
    px = res.matches[res.inlier_mask, :2]
    theta = np.arccos(np.clip(res.camera.pixels_to_rays(px)[:, 2], -1, 1))
    reference = np.arccos(np.clip(read_ocamcalib(data / "calib_results.txt").pixels_to_rays(px)[:, 2], -1, 1))
    assert np.degrees(np.abs(theta - reference)).max() <= 1.5


@pytest.mark.slow
def test_new_project_of_a_third_real_pair_equals_the_command_line(shared_data, tmp_path):
    """fisheye2 2-3 as a new two-image project: Run all gives what ``omnisfm autocalibrate IMAGE1 IMAGE2`` gives
    (the same matches, parameters, R and t to 1e-9, the same inliers), the guided matches' calibration."""
    data = shared_data / "omni" / "ocamcalib_fisheye2"
    images = [data / "Fisheye2_2.jpg", data / "Fisheye2_3.jpg"]
    paths = import_images(tmp_path / "pair", images)
    walk = walk_of(new_project(tmp_path / "pair", paths), "fisheye")
    run(walk)
    res = walk.outcomes[walk.index("second")].context.result
    assert res.steps[0]["name"].startswith("guided matching") and res.inlier_mask.sum() >= 250
    assert_same_as_cli(res, autocalibrate_json(*images, "--camera", "fisheye"))


@pytest.mark.parametrize("step", ["triangulation", "statistics"])
def test_the_two_view_points_take_the_colours_of_the_images(tmp_path, step):
    """After the walkthrough's triangulation (and its final result) the 3D pane colours the pair's points "by image
    colour": each point has the colour of the images where its track is seen (the rendered room is colourful), not
    one grey. The colours are sampled in the background job, so applying a step reads no image."""
    from core.io.images import read_image

    folder = tmp_path / "room"
    shutil.copytree(SAMPLE, folder)
    p = load_project(folder)
    walk = walk_of(p, "fisheye")
    run(walk, upto=walk.index(step))
    p, changed = apply_outcome(p, walk.input, walk.outcomes[walk.index(step)], walk.results(), walk.family)
    assert changed == "reconstruction"
    rec = p.reconstruction
    colors = np.asarray(rec.point_colors, float)
    assert len(colors) > 100 and colors.std(axis=0).min() > 20          # not a single grey
    image = read_image(p.image_path(0))[:, :, ::-1].astype(float)         # RGB
    obs = p.points.obs
    in0 = obs[:, 1] == 0
    xy_of_track = dict(zip(obs[in0, 0].astype(int), obs[in0, 2:4]))
    near = []
    for track, colour in zip(rec.point_track_ids, colors):
        x, y = np.round(xy_of_track[int(track)]).astype(int)
        patch = image[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2].reshape(-1, 3)
        near.append(np.min(np.abs(patch - colour).max(axis=1)) <= 40)
    assert np.mean(near) > 0.8           # the mean over both views lies near the pixel of image 0


@pytest.mark.slow
def test_the_noncentral_step_sets_the_model_the_project_uses(tmp_path):
    """The simulated rig of Fig. 13 (bench/noncentral_room.py) as a project: the walkthrough's noncentral step keeps
    the noncentral rig, the project records it (and keeps it over a save and reopen), the step says which camera
    the later steps use, and a step that replaces the calibration drops the rig (it was compared with another)."""
    from bench.noncentral_room import RoomConfig, simulate
    from tests.cli_helpers import run_omnisfm

    cfg = RoomConfig(n_points=300, seed=3, sigma_px=0.5)
    sim = simulate(cfg)
    matches = tmp_path / "MATCHES.json"
    matches.write_text(json.dumps({"image_size": [1520, 1500], "view_field": sim.model.view_field(sim.params).to_dict(),
                                   "fov_deg": 2 * cfg.theta_rim_deg,
                                   "matches": np.hstack([sim.pixels1, sim.pixels2]).tolist()}))
    folder = tmp_path / "rig"
    proc = run_omnisfm("autocalibrate", "--matches", matches, "--camera", "paracatadioptric", "--no-noncentral",
                       "--quiet", "--save-project", folder, timeout=600)
    assert proc.returncode == 0, proc.stderr
    p = load_project(folder)
    assert p.model_used == "central" and p.noncentral is None
    walk = walk_of(p, "paracatadioptric")
    k = walk.index("noncentral")
    run(walk, upto=k)
    for out in walk.outcomes[:k + 1]:
        if out is not None:
            p, _ = apply_outcome(p, walk.input, out, walk.results(), walk.family)
    result = walk.outcomes[k].result
    assert result.numbers["kept"] == "noncentral" and result.model == "noncentral parabolic"
    assert "they continue with the central camera" in result.message
    assert p.model_used == "noncentral" and p.noncentral.pair == (0, 1)
    assert p.calibration.model.name == "paracatadioptric"           # the central camera the later steps use
    assert {n: p.noncentral.param_dict[n] for n in result.params} == pytest.approx(result.params)
    save_project(p, folder)
    again = load_project(folder)
    assert again.model_used == "noncentral" and again.noncentral.std == pytest.approx(p.noncentral.std)
    # the para-catadioptric step's own camera replaces the calibration: the rig no longer describes it
    para = walk.outcomes[walk.index("para")]
    replaced, _ = apply_outcome(again, walk.input, para, walk.results(), walk.family)
    assert replaced.noncentral is None and replaced.model_used == "central"


def test_the_multi_view_verdict_names_its_doubtful_pairs_by_their_files():
    """On the 15 fisheye2 images the Multi-view row said "doubtful on their own (see their verdicts): the pairs
    (6, 14)": the 0-based indices of Fisheye2_7.jpg and Fisheye2_15.jpg, which a user reads as Fisheye2_6 and
    Fisheye2_14. The row's texts name the pairs by their files, as its "initial pair" line does."""
    from types import SimpleNamespace

    from app.image_names import image_names, with_image_names
    from core.pipeline.multi_view.sequence import sequence_verdict
    from core.pipeline.verdict import DOUBTFUL, GOOD, Verdict

    project = SimpleNamespace(images=[SimpleNamespace(path=f"images/Fisheye2_{k + 1}.jpg") for k in range(15)])

    def pair(status):
        return SimpleNamespace(verdict=Verdict(status, ("",)), median_parallax_deg=5.0)

    verdict = sequence_verdict({(6, 14): pair(DOUBTFUL), (3, 4): pair(DOUBTFUL), (0, 1): pair(GOOD)}, None)
    text = next(with_image_names(r, image_names(project)) for r in verdict.reasons if "on their own" in r)
    assert "the pairs Fisheye2_7.jpg–Fisheye2_15.jpg, Fisheye2_4.jpg–Fisheye2_5.jpg" in text, text
    assert "(6, 14)" not in text and "Fisheye2_1.jpg" not in text
