# task=export (anomalyzoo/deploy/export_task.py): ONNX + weights.pt (a weights_only state dict) + export.json with the fitted threshold.
int8: false            # also write model_int8.onnx, statically quantized on the run's calibration frames
