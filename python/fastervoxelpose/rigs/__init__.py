"""Camera rigs as people have them: the file formats (:mod:`.formats`) and the sanity report (:mod:`.check`)."""
