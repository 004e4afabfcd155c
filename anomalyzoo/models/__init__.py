"""Networks: blocks, encoders, decoders, skip styles and the model zoo."""
from anomalyzoo.models import decoders, encoders, skips, zoo  # noqa: F401  (registration)
from anomalyzoo.models import backbones, colorhist, feature_gauss, fused, memae, padim, patchcore, vae  # noqa: F401  (registration)
from anomalyzoo.models import framepred, motion_gauss  # noqa: F401  (registration: temporal)
