"""Files in and out: 2D keypoint readers, the input sources of inference, the result files (JSONL)
and model checkpoints."""
