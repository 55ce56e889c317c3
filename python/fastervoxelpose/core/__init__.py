"""The bottom layer, free of torch: cameras, spaces, heatmap geometry, skeletons, coverage, the model
configuration, argument checks and the one wrapper of the compiled Rust core (:mod:`.kernels`)."""
