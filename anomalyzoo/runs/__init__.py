"""Run, stream and export directories: their file names and who may write into them.

Imports no torch: the dashboard, the summary table and a plain ``ls`` of a run
must not need a deep-learning stack.
"""
