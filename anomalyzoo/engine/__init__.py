"""Training: the Lightning systems, the data module, DDP, and the fit/test/generate tasks."""
from anomalyzoo.engine import tasks  # noqa: F401  (registers TASKS)
