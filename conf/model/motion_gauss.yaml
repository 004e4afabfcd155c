# A Gaussian on how a clip changes, MODELS['motion_gauss'] in anomalyzoo/models/motion_gauss.py:
# per cell of a grid, the first-to-last change of colour and detail and the motion between
# consecutive frames; fitted in closed form on the normal training clips, scored by
# Mahalanobis distance. It sees change, not state, so it is meant to join model=fused.
#   python -m anomalyzoo model=motion_gauss data=saras
defaults:
  - override /threshold@_global_.threshold: single
  - _self_
name: motion_gauss
input_size: 64
batch_size: 64
epochs: 1         # one pass over the normal clips: the fit is closed form
clip:             # data/clips.py: the clip ending at the scored frame
  length: 5       # frames, the scored one included
  stride: 2       # cached frames between them: 8 cached frames, 0.64 s of SARAS at 12.5 fps
grid: 4           # cells per side (divides input_size)
shrinkage: oas    # covariance shrinkage: oas or a weight in [0, 1]
optim:            # read by the shared system builder; unused by this model
  lr: 0.0
  weight_decay: 0.0
