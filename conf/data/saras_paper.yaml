# The paper's SARAS protocol size on the synthetic stand-in: 18 normal training clips (the
# paper's count, also the default's) and about the paper's 4,799 test frames: 36 test clips
# of 266 native frames, 4,788 scored at stride 2.
#   python -m anomalyzoo model=resae data=saras_paper threshold=single
defaults:
  - saras
  - _self_

synthetic:
  test_videos: 36
  test_frames: 266
