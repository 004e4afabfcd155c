"""``data=cholec80``: the distributed Cholec80 layout plus an ``anomalies.csv``.

    <root>/videos/videoNN.mp4
    <root>/phase_annotations/videoNN-phase.txt   optional; validated when present
    <root>/tool_annotations/videoNN-tool.txt     optional; validated when present
    <root>/anomalies.csv                          optional; without it every frame is normal
"""
from __future__ import annotations

import warnings
from pathlib import Path

from anomalyzoo.data import annotations, video
from anomalyzoo.data.sources.base import (VideoPlan, VideoSource, check_splits, declared_splits,
                                          list_videos, read_anomalies_if_present)
from anomalyzoo.data.sources.roots import resolve_root
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import DATASETS
from anomalyzoo.runs.reading import optional_file

@DATASETS.register("cholec80")
class Cholec80(VideoSource):
    """Only the anomaly labels reach FrameSet; the phase and tool files are parsed to
    report a malformed one (file and line) before any decoding, then dropped."""

    def plan(self) -> VideoPlan:
        root = resolve_root(self.cfg, "cholec80")
        paths = list_videos(root / "videos")
        if not paths:
            raise AnomalyzooError("no .mp4 videos found", path=root / "videos")
        splits = declared_splits(self.cfg)
        for name, ids in splits.items():
            if ids is None:
                raise AnomalyzooError("declare this split's video ids", key=f"data.splits.{name}")
        check_splits(splits, paths, "data.splits")
        infos = {v: video.probe(paths[v]) for ids in splits.values() for v in ids}
        lengths = {v: self._read_surgical_labels(root, v, info.frame_count)
                   for v, info in infos.items()}
        spans = read_anomalies_if_present(root, "cholec80")
        annotations.check_spans(spans, paths, {v: i.frame_count for v, i in infos.items()})
        return VideoPlan(infos, splits, spans, lengths)

    def _read_surgical_labels(self, root: Path, video_id: str, frame_count: int) -> int:
        """Validate the phase/tool files; returns the usable length (shorter of labels and video)."""
        length = frame_count
        phase_path = root / "phase_annotations" / f"{video_id}-phase.txt"
        if optional_file(phase_path, "phase file") is not None:
            phases = annotations.read_phases(phase_path)
            length = annotations.truncate_to_video(len(phases), frame_count, phase_path)
        tool_path = root / "tool_annotations" / f"{video_id}-tool.txt"
        if optional_file(tool_path, "tool file") is not None:
            frames, _ = annotations.read_tools(tool_path)
            past = int((frames >= length).sum())
            if past:
                warnings.warn(f"{tool_path}: {past} tool rows past the video's last frame "
                              f"{length - 1} are ignored", stacklevel=2)
        return length
