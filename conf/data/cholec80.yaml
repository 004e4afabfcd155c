# data=cholec80: Cholec80 in its distributed layout (videos/, phase_annotations/,
# tool_annotations/) plus anomalies.csv. See docs/data.md.
name: cholec80                 # registered source (anomalyzoo/data/sources/cholec80.py)
root: null                     # your Cholec80 copy; null = synthetic copy generated on first use
image_size: ${model.input_size}  # frames are resized (whole frame, INTER_AREA) to image_size^2; must equal model.input_size
preprocess_version: 3          # how frames are area-averaged to image_size^2 (data/preprocess.py); a run records it, and a run without it used 1
stride: 2                      # keep every 2nd native frame (the short synthetic videos need it); real Cholec80 is commonly used at 1 fps = stride 25
cache_dir: ${oc.env:ANOMALYZOO_CACHE,${oc.env:HOME}/.cache/anomalyzoo}  # frame cache + synthetic copies
num_workers: 0                 # DataLoader workers (frames come memory-mapped from the cache)
splits:                        # video ids per split; no video may be in two splits; a range a01..a09 expands
  train: [video01..video18]    # normal frames only (real Cholec80: e.g. [video01..video65], the paper's 65 normal videos)
  calib: [video19..video24]    # held-out normal frames for threshold fitting
  test: [video25..video120]    # every frame, labelled from anomalies.csv
synthetic:                     # passed to anomalyzoo.data.synthetic.generate when root is null
  seed: 0                      # same seed, same videos
  intensity: 1.0               # anomaly strength; lower is subtler
