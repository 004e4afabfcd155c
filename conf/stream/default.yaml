# task=stream (anomalyzoo/stream/task.py): how a video file or camera is scored live.
mode: offline          # offline: every frame, as fast as possible | realtime: keep the source's pace, drop (and count) frames when behind
stride: null           # score every k-th native frame; null = the run's data.stride, so labels line up with its test stage
batch_size: auto       # frames per forward pass; auto = 1 per source realtime, 16 offline. The first waits, the rest are only those already decoded (never adds latency)
latency_budget_ms: 40  # realtime infer.path=auto: the fastest measured path whose p90 latency fits (null: the fastest)
queue_size: 8          # decoded frames buffered between the reader thread and the model (>= 1)
pace_fps: null         # realtime replay rate of a file; null = the file's fps (cameras pace themselves)
smoothing: none        # none | moving_average | exponential (anomalyzoo/decision/smoothing.py); none = the test stage's labels
window: 5              # moving_average: scored frames averaged
alpha: 0.3             # exponential: weight of the newest frame
open_frames: 2         # consecutive anomalous frames that open an event
close_frames: 3        # consecutive normal frames that close it
console: true          # live fps / latency / state line
dashboard: false       # true: serve the live dashboard (needs `pip install -e ".[dashboard]"`); see docs/deployment.md
dashboard_host: 127.0.0.1  # bind address; anything else exposes frames of the video to the network
dashboard_port: 8765   # 0 = any free port (printed on start)
events: per_source     # several sources (source=[a,b]): per_source = each source raises its own events | joint = one event stream, a frame index anomalous when any source's frame is (decision/joint.py)
allow_degenerate_threshold: false  # true: stream with a threshold that flags every frame or none (decision/thresholds.py degenerate), otherwise refused
