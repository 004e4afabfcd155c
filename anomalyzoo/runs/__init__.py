"""Run, stream and export directories: their file names (layout), checked readers (reading),
atomic writers (writing), the run directory (rundir), its stored errors (errors_store), the
stream files' format (stream_files) and who may write into a directory (owner).

Imports no torch: the dashboard, the summary table and a plain ``ls`` of a run must not
need a deep-learning stack (tests/project/test_layering.py checks it). Loading a checkpoint is
models/weights.py's; rebuilding a trained system is engine/build.py's.
"""
