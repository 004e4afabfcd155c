# Native focus: MODELS['focus'] in anomalyzoo/models/focus.py. A frame's error is
# ln((1 + 1020²) / (1 + its focus measure)), the measure being the variance of the Laplacian
# of its luma at the NATIVE size (1020² is the largest it can be for 8-bit frames),
# measured where the frame is decoded (data/cache.py, beside the cache entry), before the
# resize to input_size averages blur away. The pixels at input_size are never read, so
# input_size only sets the cache entry the frames come with (the smallest cache: 32; 64 lets
# it join model=fused_best's 128 px members).
# Nothing is learned: the one fitting epoch counts the normal frames; the threshold is fitted
# on the calibration errors as for every model, and in model=fused its error is a robust z
# like any member's. The stream measures it in its reader thread; an export and the ONNX
# paths refuse it (their graph takes pixels only).
# Only a loss of focus is the anomaly (a sharper view than usual is not): one threshold.
defaults:
  - override /threshold@_global_.threshold: single
  - _self_
name: focus
input_size: 64
batch_size: 64
epochs: 1           # one pass over the normal frames: nothing to fit
optim:              # read by the shared system builder; unused: nothing is fitted by gradient
  lr: 0.0
  weight_decay: 0.0
