"""After detection: stable person ids across frames (:mod:`.tracker`), temporal smoothing
(:mod:`.smoothing`) and per-track trajectories (:mod:`.trajectories`)."""
