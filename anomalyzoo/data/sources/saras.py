"""``data=saras``: a folder of clips, SARAS phantom style.

    <root>/train/*.mp4     normal clips; the last ``calib_videos`` become calibration
    <root>/test/*.mp4      test clips
    <root>/anomalies.csv   ``video`` is the clip's file stem; optional
"""
from __future__ import annotations

from anomalyzoo.data import annotations, video
from anomalyzoo.data.sources.base import (VideoPlan, VideoSource, check_splits, id_list,
                                          list_videos, read_anomalies_if_present)
from anomalyzoo.data.sources.roots import resolve_root
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import DATASETS


def calib_clips(value, train: list[str]) -> list[str]:
    """``calib_videos`` is a list of train clip stems, or N = the last N in sorted order."""
    if isinstance(value, int) and not isinstance(value, bool):
        if not 0 <= value < len(train):
            raise AnomalyzooError(f"must be between 0 and {len(train) - 1} (there are "
                                  f"{len(train)} train clips), got {value}",
                                  key="data.calib_videos")
        return train[len(train) - value:] if value else []
    return id_list(value, "data.calib_videos") or []


@DATASETS.register("saras")
class Saras(VideoSource):
    def plan(self) -> VideoPlan:
        root = resolve_root(self.cfg, "saras")
        train_paths, test_paths = list_videos(root / "train"), list_videos(root / "test")
        if not train_paths:
            raise AnomalyzooError("no .mp4 training clips found", path=root / "train")
        shared = sorted(set(train_paths) & set(test_paths))
        if shared:
            raise AnomalyzooError(f"clip name(s) {', '.join(shared)} appear in both train/ "
                                  f"and test/; stems must be unique", path=root)
        train = sorted(train_paths)
        calib = calib_clips(self.cfg.get("calib_videos", 0), train)
        splits = {"train": [v for v in train if v not in calib], "calib": calib,
                  "test": sorted(test_paths)}
        calib_not_train = sorted(set(calib) - set(train_paths))
        if calib_not_train:
            raise AnomalyzooError(f"calibration clips must be train/ clips, not "
                                  f"{', '.join(calib_not_train)}", key="data.calib_videos")
        paths = {**train_paths, **test_paths}
        check_splits(splits, paths, "data.calib_videos")
        infos = {v: video.probe(paths[v]) for ids in splits.values() for v in ids}
        spans = read_anomalies_if_present(root, "saras")
        annotations.check_spans(spans, paths, {v: i.frame_count for v, i in infos.items()})
        return VideoPlan(infos, splits, spans, {v: i.frame_count for v, i in infos.items()})
