"""Development-only code: PyTorch references, training and ONNX export (never imported at run time)."""
