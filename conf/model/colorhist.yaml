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
# It is not trained: engine.tasks.fit calls fit_normal(train frames) in one pass,
# so trainer.* and loss= do not apply; every score= key holds the same distance.
name: colorhist
input_size: 128
batch_size: 64
epochs: 0           # fitted in closed form: no training epochs
space: hsv          # hsv | rgb
bins: [16, 8, 8]    # histogram bins per channel (hue, saturation, value or R, G, B)
shrinkage: 0.1      # weight of the (mean variance x identity) target in the shrunk covariance
optim:              # read by the shared system builder; unused by this model
  lr: 0.0
  weight_decay: 0.0
