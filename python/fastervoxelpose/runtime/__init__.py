"""Running a trained model: loading (torch or ONNX), the model zoo, ONNX export and inference, the
streaming :class:`~fastervoxelpose.runtime.pipeline.Pipeline`."""
