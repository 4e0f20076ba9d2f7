"""Many views (Mičušík–Pajdla §4.1.3, §4.2.3): ``omnisfm reconstruct``.

* :mod:`.view_graph` -- which images match and in which order to chain them;
* :mod:`.tracks` -- tracks over the pairs' matches (union-find);
* :mod:`.averaging` -- the pairs' cameras averaged in one model;
* :mod:`.chaining` -- relative poses and scales chained into one trajectory;
* :mod:`.sequence` -- the sequence reconstruction and its global bundle adjustment;
* :mod:`.incremental` -- one pair calibrated, the other images registered by absolute pose on rays;
* :mod:`.sequence_project` -- a project folder reconstructed and saved;
* :mod:`.densify` -- every posed pair matched again, one more global adjustment;
* :mod:`.posed_matching` -- guided matching of the pairs of a reconstruction;
* :mod:`.rematch` -- the pairs matched again with the calibrated camera where the incremental structure stopped.
"""

#: the structures of a reconstruction of a project matched here (``SequenceOptions.structure``), the default first:
#: one pair autocalibrated and the other images registered (:mod:`.incremental`), or every chained pair
#: autocalibrated, averaged and chained (:mod:`.sequence`)
STRUCTURES = ("incremental", "pairwise")
