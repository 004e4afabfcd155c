"""anomalyzoo: unsupervised anomaly detection in endoscopic surgical video."""
__version__ = "0.1.0"
