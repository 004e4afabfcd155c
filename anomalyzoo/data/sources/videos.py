"""``data=videos``: the user's own recordings, from a list and/or glob of files.

Video ids are file stems. Default splits: test = the videos named in the
anomalies csv, calib = the last remaining video in sorted order (when at least
one other is left to train on), train = the rest.
"""
from __future__ import annotations

import glob
from pathlib import Path

from anomalyzoo.data import annotations, video
from anomalyzoo.data.sources.base import (VideoPlan, VideoSource, check_splits, config_value,
                                          declared_splits, default_splits)
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import DATASETS
from anomalyzoo.runs.reading import require_regular_file


def expand_paths(value) -> dict[str, Path]:
    """``paths``: one entry or a list; each a file or a glob (``**`` allowed)."""
    entries = [value] if isinstance(value, str) else [str(v) for v in value]
    found: dict[str, Path] = {}
    for entry in entries:
        pattern = str(Path(entry).expanduser())
        if glob.has_magic(pattern):
            # folders a pattern matches are passed over; a FIFO or device it matches is refused
            matches = [require_regular_file(Path(p), "video file", "data.paths")
                       for p in sorted(glob.glob(pattern, recursive=True)) if not Path(p).is_dir()]
            if not matches:
                raise AnomalyzooError(f"pattern {entry!r} matches no files", key="data.paths")
        else:
            matches = [require_regular_file(Path(pattern), "video file", "data.paths")]
        for p in matches:
            if p.stem in found and found[p.stem] != p:
                raise AnomalyzooError(f"two videos share the id '{p.stem}': {found[p.stem]} "
                                      f"and {p}; video ids are file stems", key="data.paths")
            found[p.stem] = p
    if not found:
        raise AnomalyzooError("no videos given", key="data.paths")
    return found


@DATASETS.register("videos")
class Videos(VideoSource):
    def plan(self) -> VideoPlan:
        paths = expand_paths(config_value(self.cfg, "paths"))
        csv_path = self.cfg.get("anomalies")
        spans = annotations.read_anomalies(Path(str(csv_path)).expanduser()) if csv_path else []
        annotations.check_spans(spans, paths, {})
        splits = default_splits(declared_splits(self.cfg), paths, spans)
        check_splits(splits, paths, "data.splits")
        infos = {v: video.probe(paths[v]) for ids in splits.values() for v in ids}
        counts = {v: i.frame_count for v, i in infos.items()}
        annotations.check_spans(spans, paths, counts)
        return VideoPlan(infos, splits, spans, counts)
