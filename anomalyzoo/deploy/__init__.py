"""Deployment: inference paths, the one predictor every task scores with, the deployed model
and its loaders, ONNX and int8 files, and the export task."""
from anomalyzoo.deploy import export_task  # noqa: F401  (registers task=export)
