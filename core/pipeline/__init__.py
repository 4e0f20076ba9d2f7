"""The paper's structure, one subpackage per part (COLMAP's controllers -> mapper -> estimators).

* :mod:`core.pipeline.two_view` -- the two-view autocalibration of Mičušík–Pajdla §4.2-4.4: the hierarchy of
  models per camera family (§4.2.2), its steps, the choice of family (GRIC) and lens model (BIC), the
  degenerate motions (§4.4), triangulation and bundle adjustment (§4.3), the noncentral refinement (§5.3);
* :mod:`core.pipeline.multi_view` -- sequences of many views (§4.1.3, §4.2.3): the view graph, tracks,
  averaging of the pairs' cameras, chaining, the global bundle adjustment, densification and the guided
  matching of posed pairs;
* :mod:`core.pipeline.lines` -- structure and motion from lines (Bartoli–Sturm §6).
"""
