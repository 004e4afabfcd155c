# data=folder: still images under normal/ and anomalous/<type>/.
name: folder                   # registered source (anomalyzoo/data/sources/folder.py)
root: ???                      # folder holding normal/ and (optionally) anomalous/<type>/
image_size: ${model.input_size}  # images are resized (whole image, INTER_AREA) to image_size^2
stride: 1                      # keep every stride-th image in sorted order
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # decoded-image cache
num_workers: 0                 # DataLoader workers (images come memory-mapped from the cache)
split_fractions:               # how normal images are divided; all anomalous images are test
  train: 0.7
  calib: 0.15
  test: 0.15
seed: 0                        # fixed shuffle of normal images before the split
