# Memory-augmented autoencoder after Gong et al., "Memorizing Normality to Detect
# Anomaly", ICCV 2019 -- MODELS['memae'] in anomalyzoo/models/memae.py.
# resae's encoder stages -> memory read at every position of the 8x8 code -> resae's decoder.
#
# As in the paper: addressing weights = softmax over cosine similarity between a query
# and each of N memory slots; hard shrinkage max(w - lambda, 0) * w / (|w - lambda| + eps)
# with L1 re-normalisation; entropy of the weights added to the loss (weight alpha = 0.0002).
#
# Simplified / chosen:
# - 2-D conv stages on single RGB frames, not 3-D convs on 16-frame grey cuboids;
# - N = 100 slots (the paper used 2000 for video) and lambda = 2/N, inside the paper's
#   recommended [1/N, 3/N];
# - a softmax temperature on the cosine: the paper's plain softmax over values in
#   [-1, 1] is near-uniform for many slots, so shrinkage would zero every weight
#   (the authors' released code uses an unnormalised dot product instead);
# - no long skips (they would carry the input around the memory); model.skip other
#   than none is an error.
defaults:
  - resae
  - _self_
name: memae
skip: none
memory:
  slots: 100
  shrink_threshold: 0.02  # lambda; 0 disables shrinkage
  temperature: 0.1
  entropy_weight: 2.0e-4  # alpha
