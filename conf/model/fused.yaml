# Several finished detectors fused into one: MODELS['fused'] in anomalyzoo/models/fused.py.
# Each member is a finished run on this same data (its trained network and score); its error
# becomes a robust z-score, (error - median) / (1.4826 MAD) over the calibration normals, and a
# rule of FUSION_RULES combines the z-scores. The fit is one pass over the CALIBRATION split
# (never the training frames, on which an autoencoder's errors are biased low, and never a
# label); the threshold is then fitted on the fused calibration scores as for any model. The
# members' configs and weights are copied into this run, so it re-scores and exports alone.
#   python -m anomalyzoo model=fused 'model.members=[runs/ae,runs/features,runs/hist]'
# A member is a run directory, or {run: DIR, score: NAME, two_sided: BOOL}: score picks
# another of a reconstructor's scores (default: the run's own), two_sided enters |z| (an RMSE
# that smoke lowers and camera-out raises).
# the fused z rises for every member's anomalies: one threshold (threshold= still wins)
defaults:
  - override /threshold@_global_.threshold: single
  - _self_
name: fused
input_size: 128      # a multiple of every member's: a smaller member sees the frame area-averaged down
batch_size: 16       # its test stage runs every member at this batch: a backbone is fastest at 16 on CPU
epochs: 1            # one pass over the calibration normals: the fit is closed form
members: []          # required: finished run directories (see above)
rule: max_z          # max_z (one surprised member is enough) | mean_z | gauss_z (learned on calibration normals)
optim:               # read by the shared system builder; unused by this model
  lr: 0.0
  weight_decay: 0.0
