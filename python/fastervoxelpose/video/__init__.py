"""Videos in: synchronised cameras (:mod:`.reader`), 2D detection through rtmlib
(:mod:`.detector`), the detected frames as inference input (:mod:`.frames`) and the reprojected
skeletons drawn over the videos (:mod:`.overlay`)."""
