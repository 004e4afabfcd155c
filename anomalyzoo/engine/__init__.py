"""Lightning system, data module, inference and the fit/test/... tasks."""
from anomalyzoo.engine import tasks  # noqa: F401  (registers TASKS)
