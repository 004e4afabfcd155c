"""Lightning system, data module, inference and the fit/test/... tasks."""
from anomalyzoo.engine import tasks  # noqa: F401  (registers TASKS)
from anomalyzoo.engine import export, stream  # noqa: F401  (registers task=export, task=stream)
