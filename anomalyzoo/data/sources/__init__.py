"""Dataset sources; importing this package registers each in ``DATASETS``."""
from anomalyzoo.data.sources import cholec80, folder, frames, saras, videos  # noqa: F401  (registration)
