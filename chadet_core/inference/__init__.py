"""Running a trained network: weights files, the predictor, ONNX export, inspection and camera poses."""
