# Future-frame prediction (Liu et al., CVPR 2018), MODELS['framepred'] in
# anomalyzoo/models/framepred.py: the paper's residual autoencoder blocks (resae_lite's,
# 64 px, additive long skips) whose encoder takes the clip's past frames and whose decoder
# predicts its last frame. Scored by how the prediction differs from the real frame: the
# default's detail ratio (how much of the frame's detail the prediction lacks); score=psnr
# or score=rmse re-score the same run (every built-in score is stored).
#   python -m anomalyzoo model=framepred data=saras
#   python -m anomalyzoo -m model=framepred data=saras model.clip.length=2,4,6
defaults:
  - resae_lite
  - override /score@_global_.score: detail_ratio
  - override /threshold@_global_.threshold: single
  - _self_
name: framepred
clip:             # data/clips.py: the clip ending at the scored frame
  length: 4       # frames, the scored one included: 3 past frames predict the 4th
  stride: 2       # cached frames (data.stride apart) between them: 0.5 s of SARAS at 12.5 fps
