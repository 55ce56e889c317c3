"""What you watch: synchronised cameras in (:mod:`.reader`), 2D detection through rtmlib
(:mod:`.detector`), the detected frames as inference input (:mod:`.frames`); out, the reprojected
skeletons drawn over the videos (:mod:`.overlay`), PNG pictures of a frame (:mod:`.pictures`) and
Rerun recordings (:mod:`.recording`)."""
