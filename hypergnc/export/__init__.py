"""Export: bake a checkpoint into a bundle. ``manifest`` is NumPy-free; ``bake`` and ``onnx_writer`` need torch /
onnx and are imported on use."""
