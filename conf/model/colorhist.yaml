# Non-deep baseline: colour histograms + a Gaussian one-class model,
# MODELS['colorhist'] in anomalyzoo/models/colorhist.py. In the style of the
# hand-crafted endoscopy detectors the paper's related work cites (RGB/HSV colour
# features for bleeding, e.g. Okamoto et al.; saturation analysis for smoke,
# Leibetseder et al.).
#
# Simplified / chosen:
# - unsupervised: those works train an SVM on labelled anomalies; here a Gaussian is
#   fitted to normal training frames and the error is the Mahalanobis distance to it;
# - features: one histogram per colour channel (sqrt, Hellinger embedding) plus the
#   mean gradient magnitude and the Laplacian spread of brightness; no superpixels,
#   no YIQ, no higher moments;
# - the covariance is shrunk toward its mean variance times identity (shrinkage) so
#   it stays invertible with few frames and with colour bins no normal frame uses.
# It is not trained by gradient: fit runs one Lightning epoch that accumulates the
# features' sums over the normal training frames (FrameScorer.observe) and fits the
# Gaussian at its end, so loss= and the optimiser do not apply; every score= key
# holds the same distance.
name: colorhist
input_size: 128
batch_size: 16      # as feature_gauss's: members that read the same batches share one fitting pass
epochs: 1           # one pass over the normal frames: the fit is closed form
space: hsv          # hsv | rgb
bins: [16, 8, 8]    # histogram bins per channel (hue, saturation, value or R, G, B)
shrinkage: 0.1      # weight of the (mean variance x identity) target in the shrunk covariance
optim:              # read by the shared system builder; unused by this model
  lr: 0.0
  weight_decay: 0.0
