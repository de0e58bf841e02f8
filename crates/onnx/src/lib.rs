//! retrofit-onnx (to be written).
