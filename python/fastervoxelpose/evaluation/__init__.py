"""How good a model is: the published metrics (:mod:`.metrics`), held-out evaluation
(:mod:`.heldout`) and the tracker study (:mod:`.tracking`)."""
