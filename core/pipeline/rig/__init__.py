"""Camera rigs: K lenses (sensors) fixed to one body, calibrated from their own frames (issue 21).

* :mod:`.transform_averaging` -- the fixed transform between two lenses from each lens's own poses of the same
  frames (rotation averaging on SO(3), hand-eye translation with the ratio of the scales);
* :mod:`.calibrate` -- the whole rig: per-lens many-view runs, the rig transforms, tracks over every sensor and
  frame, the rig bundle adjustment (:mod:`core.optim.rig_ba`), standard deviations, verdict, RESULT.json's list.
"""
