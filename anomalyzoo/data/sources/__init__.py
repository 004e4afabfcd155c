"""Dataset sources; importing this package registers each in ``DATASETS``."""
from anomalyzoo.data.sources import cholec80, folder, saras, videos  # noqa: F401  (registration)
