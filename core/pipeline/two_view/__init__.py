"""Two-view autocalibration (Mičušík–Pajdla §4.2-4.4, §5.3): ``omnisfm autocalibrate``.

* :mod:`.hierarchy` -- the steps of each camera family (§4.2.2) and ``--camera auto``;
* :mod:`.steps` -- the estimation steps (zero-, one-, two-parameter models, mirrors) on a
  :class:`.state.TwoViewState`;
* :mod:`.family_choice` (GRIC between families), :mod:`.lens_choice` (BIC over the lens-model ladder),
  :mod:`.influence` (matches whose removal alone moves theta(r));
* :mod:`.degeneracy` -- degenerate motions (§4.4, eq. 23), parallax and coverage warnings;
* :mod:`.structure` -- triangulation and the two-view bundle adjustment (§4.3);
* :mod:`.noncentral` -- the noncentral refinement of mirrors (§5.3, eqs. 24, 25);
* :mod:`.autocalibrate` -- the driver from matches or two images to a :class:`.autocalibrate.TwoViewResult`;
* :mod:`.project_export` -- a result saved as a project folder.
"""
