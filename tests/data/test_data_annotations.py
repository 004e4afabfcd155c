"""anomalies.csv and Cholec80 phase/tool parsing: values, and errors naming file:line."""
from __future__ import annotations

import numpy as np
import pytest

from anomalyzoo.data import annotations
from anomalyzoo.errors import AnomalyzooError
from data_fixtures import write_anomalies

TOOL_HEADER = "Frame\tGrasper\tBipolar\tHook\tScissors\tClipper\tIrrigator\tSpecimenBag\n"


def test_anomaly_spans_label_frames_inclusively(tmp_path):
    path = write_anomalies(tmp_path / "anomalies.csv", [("v1", 2, 4, "smoke"), ("v1", 8, 8, "bleeding"),
                                                        ("v2", 0, 1, "defocus")])
    spans = annotations.read_anomalies(path)
    annotations.check_spans(spans, {"v1", "v2"}, {"v1": 10, "v2": 2})
    labels, types = annotations.label_frames(spans, "v1", np.arange(0, 10, 2))
    assert labels.tolist() == [0, 1, 1, 0, 1]
    assert types.tolist() == ["normal", "smoke", "smoke", "normal", "bleeding"]


@pytest.mark.parametrize("text, line, match", [
    ("video,start,end,type\n", 1, "header must be exactly"),
    ("video,start_frame,end_frame,type\nv1,1,2\n", 2, "expected 4 comma-separated fields"),
    ("video,start_frame,end_frame,type\nv1,0,1,smoke\nv1,x,2,smoke\n", 3, "start_frame must be an integer"),
    ("video,start_frame,end_frame,type\nv1,5,2,smoke\n", 2, "5 > 2"),
    ("video,start_frame,end_frame,type\nv1,-1,2,smoke\n", 2, ">= 0"),
    ("video,start_frame,end_frame,type\nv1,1,2,normal\n", 2, "reserved"),
    ("", 1, "header must be exactly"),
    ("video,start_frame,end_frame,type\nv1,1,2," + "x" * 200_000 + "\n", 2, "not valid CSV"),
    ("video,start_frame,end_frame,type\nv1,1_0,20,smoke\n", 2, "start_frame must be an integer"),
    ("video,start_frame,end_frame,type\nv1,0,1" + "0" * 18 + ",smoke\n", 2, "at most 18 digits"),
])
def test_malformed_anomaly_csv_names_file_and_line(tmp_path, text, line, match):
    path = tmp_path / "anomalies.csv"
    path.write_text(text)
    with pytest.raises(AnomalyzooError, match=match) as err:
        annotations.read_anomalies(path)
    assert (err.value.path, err.value.line) == (str(path), line)
    assert f"{path}:{line}" in str(err.value)


def test_span_checks_name_the_row(tmp_path):
    path = write_anomalies(tmp_path / "anomalies.csv", [("v1", 0, 1, "smoke"), ("v9", 0, 1, "smoke")])
    with pytest.raises(AnomalyzooError, match="'v9' is not in the dataset") as err:
        annotations.check_spans(annotations.read_anomalies(path), {"v1"}, {"v1": 5})
    assert err.value.line == 3
    path = write_anomalies(tmp_path / "anomalies.csv", [("v1", 3, 5, "smoke")])
    with pytest.raises(AnomalyzooError, match="end_frame 5 is past the end") as err:
        annotations.check_spans(annotations.read_anomalies(path), {"v1"}, {"v1": 5})
    assert f"{path}:2" in str(err.value)


def test_phases_are_mapped_by_name(tmp_path):
    path = tmp_path / "video01-phase.txt"
    path.write_text("Frame\tPhase\n0\tPreparation\n1\tClippingCutting\n2\tGallbladderRetraction\n")
    assert annotations.read_phases(path).tolist() == ["Preparation", "ClippingCutting",
                                                      "GallbladderRetraction"]
    path.write_text("Frame\tPhase\n0\tPreparation\n1\tSuturing\n")
    with pytest.raises(AnomalyzooError, match="unknown phase 'Suturing'") as err:
        annotations.read_phases(path)
    assert f"{path}:3" in str(err.value)
    path.write_text("Frame\tPhase\n0\tPreparation\n2\tPreparation\n")
    with pytest.raises(AnomalyzooError, match="expected Frame 1"):
        annotations.read_phases(path)


def test_tools_parse_and_reject_non_binary(tmp_path):
    path = tmp_path / "video01-tool.txt"
    path.write_text(TOOL_HEADER + "0\t1\t0\t0\t0\t0\t0\t0\n25\t1\t1\t0\t0\t0\t0\t1\n")
    frames, presence = annotations.read_tools(path)
    assert frames.tolist() == [0, 25] and presence[1].tolist() == [1, 1, 0, 0, 0, 0, 1]
    path.write_text(TOOL_HEADER + "0\t1\t0\t2\t0\t0\t0\t0\n")
    with pytest.raises(AnomalyzooError, match="0 or 1") as err:
        annotations.read_tools(path)
    assert err.value.line == 2
    path.write_text(TOOL_HEADER + "0\t1\t0\t0\t0\t0\t0\t0\n-25\t1\t0\t0\t0\t0\t0\t0\n")
    with pytest.raises(AnomalyzooError, match="Frame must be >= 0") as err:
        annotations.read_tools(path)
    assert err.value.line == 3


def test_off_by_one_labels_are_truncated_with_a_warning(tmp_path):
    path = tmp_path / "video01-phase.txt"
    with pytest.warns(UserWarning, match="dropped 1 label rows"):
        assert annotations.truncate_to_video(101, 100, path) == 100
    with pytest.warns(UserWarning, match="dropped 2 trailing video frames"):
        assert annotations.truncate_to_video(98, 100, path) == 98


def test_overlapping_spans_of_different_types_name_both_lines(tmp_path):
    path = write_anomalies(tmp_path / "anomalies.csv", [("v1", 0, 3, "smoke"), ("v2", 2, 9, "bleeding"),
                                                        ("v1", 3, 6, "bleeding")])
    with pytest.raises(AnomalyzooError, match="lines 2 and 4 overlap") as err:
        annotations.read_anomalies(path)
    assert f"{path}:4" in str(err.value) and "smoke 0-3" in str(err.value)


def test_overlapping_spans_of_one_type_are_their_union(tmp_path):
    path = write_anomalies(tmp_path / "anomalies.csv", [("v1", 4, 7, "smoke"), ("v1", 2, 5, "smoke"),
                                                        ("v1", 8, 8, "bleeding")])
    labels, types = annotations.label_frames(annotations.read_anomalies(path), "v1", np.arange(10))
    assert labels.tolist() == [0, 0, 1, 1, 1, 1, 1, 1, 1, 0]
    assert types.tolist() == ["normal"] * 2 + ["smoke"] * 6 + ["bleeding", "normal"]


def test_a_utf8_bom_is_accepted_in_every_label_file(tmp_path):
    bom = "\ufeff"  # Excel and Windows Notepad write one
    (tmp_path / "anomalies.csv").write_text(bom + "video,start_frame,end_frame,type\r\nv1,1,2,smoke\r\n")
    assert [(s.video, s.start, s.end) for s in annotations.read_anomalies(tmp_path / "anomalies.csv")] \
        == [("v1", 1, 2)]
    (tmp_path / "phase.txt").write_text(bom + "Frame\tPhase\n0\tPreparation\n")
    assert annotations.read_phases(tmp_path / "phase.txt").tolist() == ["Preparation"]
    (tmp_path / "tool.txt").write_text(bom + TOOL_HEADER + "0\t1\t0\t0\t0\t0\t0\t0\n")
    assert annotations.read_tools(tmp_path / "tool.txt")[0].tolist() == [0]


@pytest.mark.parametrize("read", [annotations.read_anomalies, annotations.read_phases])
def test_bytes_that_are_not_utf8_name_their_line(tmp_path, read):
    path = tmp_path / "labels.txt"
    path.write_bytes(b"video,start_frame,end_frame,type\nv1,1,2,fum\xe9e\n")
    with pytest.raises(AnomalyzooError, match="not UTF-8") as err:
        read(path)
    assert f"{path}:2" in str(err.value)


def test_an_unreadable_label_file_is_one_line(tmp_path):
    (tmp_path / "phase.txt").mkdir()
    with pytest.raises(AnomalyzooError, match="phase.txt.*a directory, not a regular file"):
        annotations.read_phases(tmp_path / "phase.txt")
