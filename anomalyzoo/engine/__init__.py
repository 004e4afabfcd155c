"""Training and its evaluation: the Lightning systems, the data module, DDP, and the fit and
test tasks (task=generate is the data layer's, data/generate_task.py)."""
from anomalyzoo.engine import fit, reevaluate  # noqa: F401  (register task=fit, task=test)
