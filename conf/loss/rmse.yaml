# The paper's training criterion: per-image RMSE (anomalyzoo/losses.py LOSSES['rmse']).
name: rmse
