"""``task=stream`` and its parts: frame source, scoring loop, detector step, smoothing,
events, writers, and the measuring ``infer.path=auto``."""
