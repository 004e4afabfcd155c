# data=folder: still images, in one of two layouts (docs/data.md#image-folders-datafolder).
name: folder                   # registered source (anomalyzoo/data/sources/folder.py)
root: ???                      # the folder holding one of the layouts below
layout: auto                   # auto | normal_anomalous (normal/, anomalous/<type>/)
                               # | mvtec (train/good/, test/good/, test/<defect>/); auto reads the folders
image_size: ${model.input_size}  # images are resized (whole image, INTER_AREA) to image_size^2; must equal model.input_size
preprocess_version: 3          # how frames are area-averaged to image_size^2 (data/preprocess.py); a run records it, and a run without it used 1
stride: 1                      # keep every stride-th image of each folder in sorted order
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # decoded-image cache
num_workers: 0                 # DataLoader workers (images come memory-mapped from the cache)
split_fractions:               # normal_anomalous: how normal/ is divided; all anomalous images are test
  train: 0.7
  calib: 0.15
  test: 0.15
calib_fraction: 0.2            # mvtec: share of train/good/ held out as calibration normals, in (0, 1)
seed: 0                        # fixed shuffle behind split_fractions and the calib_fraction choice
