"""Live and offline streaming detection: frame source, smoothing, events, deployed models."""
