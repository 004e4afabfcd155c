# Detail kept by the reconstruction (SCORES['detail_ratio']): mean luma-gradient magnitude of the
# reconstruction / of the input. Smooth anomalies (smoke, defocus, out of trocar) raise it while they
# lower RMSE; see anomalyzoo/scores.py and the "Scores" results in docs/results.md.
name: detail_ratio
eps: 0.5   # grey levels added to both gradient magnitudes, so a flat frame stays finite
