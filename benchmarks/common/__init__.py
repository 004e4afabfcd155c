"""What the benchmark scripts share, so that no script imports another.

A script run as ``python benchmarks/<name>.py`` has benchmarks/ first on its path, so it
imports these modules as ``common.<module>``:

- ``measure``: the machine line (CPU name, load average, fp32/bf16 matmul rates) and the clock;
- ``video``: the shared 854x480 25 fps test clip, resized or upscaled;
- ``streaming``: random-weight deployed models, inference paths, decode-only readers and the
  pipeline ceiling, as the inference and stereo stream benchmarks time them;
- ``training``: the training configurations and the plain-torch training step;
- ``stored``: re-evaluating stored errors (a candidate's config, the robust z that fuses runs).
"""
