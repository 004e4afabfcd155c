"""Property-based fuzzing of everything that parses user files: anomalies.csv, the
Cholec80 phase / tool files and the folder source. Random bytes, truncation, huge
numbers and unicode may only ever end in success or one AnomalyzooError line."""
from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from anomalyzoo.data import annotations, build_splits
from anomalyzoo.data.frameset import NORMAL
from anomalyzoo.data.sources.folder import IMAGE_EXTENSIONS
from anomalyzoo.errors import AnomalyzooError
from data_fixtures import data_cfg

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

NUMBERS = st.one_of(st.integers(-3, 60), st.integers(), st.sampled_from([2**63, 2**64, 10**30])).map(str)
ODD_NUMBERS = st.sampled_from(["", " 3 ", "+4", "1e3", "0x10", "1_0", "\u0663", "3.0", "nan", "-0", "9" * 5000])
WORDS = st.sampled_from(["v1", "v2", "smoke", "bleeding", NORMAL, '"q,r"', '"', "\x00", "\ufeff", "\u2028"])
CELLS = st.one_of(NUMBERS, ODD_NUMBERS, WORDS, st.text(max_size=6))
NEWLINES = st.sampled_from(["\n", "\r\n", "\r"])


def often(common: st.SearchStrategy, rare: st.SearchStrategy, times: int = 3) -> st.SearchStrategy:
    """``common`` ``times`` times as often as ``rare``, so most examples get past the
    first check and reach the later ones."""
    # one_of() would collapse repeated branches, so draw the choice explicitly
    return st.integers(0, times).flatmap(lambda i: rare if i == times else common)


def document(header: str, odd_headers: list[str], row: st.SearchStrategy[str],
             sep: str) -> st.SearchStrategy[bytes]:
    """A header (maybe with a BOM) and rows, maybe cut anywhere; or random bytes."""
    rows = st.lists(often(row, st.lists(CELLS, max_size=9).map(sep.join), times=12), max_size=6)
    text = st.tuples(often(st.just(header), st.sampled_from(odd_headers), times=7),
                     st.sampled_from(["", "\ufeff"]), rows, NEWLINES).map(
        lambda t: (t[1] + t[3].join([t[0], *t[2]]) + t[3]).encode())
    cut = often(st.none(), st.integers(0, 300), times=5)
    return often(st.builds(lambda data, n: data[:n], text, cut), st.binary(max_size=200), times=7)


ANOMALY_ROWS = often(
    st.tuples(st.sampled_from(["v1", "v2"]), st.integers(0, 40), st.integers(0, 8),
              st.sampled_from(["smoke", "bleeding", " defocus "])).map(
        lambda r: f"{r[0]},{r[1]},{r[1] + r[2]},{r[3]}"),
    st.lists(CELLS, min_size=4, max_size=4).map(",".join))
ANOMALY_FILES = document(",".join(annotations.ANOMALIES_HEADER),
                         ["video,start,end,type", " video , start_frame,end_frame ,type", ""], ANOMALY_ROWS, ",")
PHASE_FILES = document("Frame\tPhase", ["Frame Phase", "Frame", "Phase\tFrame"], often(
    st.tuples(st.integers(0, 3), st.sampled_from(annotations.CHOLEC80_PHASES)).map(
        lambda r: f"{r[0]}\t{r[1]}"),
    st.lists(st.one_of(CELLS, st.sampled_from(annotations.CHOLEC80_PHASES)), max_size=3).map("\t".join)),
    "\t")
TOOL_HEADER = "\t".join(("Frame", *annotations.CHOLEC80_TOOLS))
TOOL_FILES = document(TOOL_HEADER, [TOOL_HEADER.replace("Hook", "Hook2"), "Frame"], often(
    st.tuples(NUMBERS, st.lists(st.sampled_from("01"), min_size=7, max_size=7)).map(
        lambda r: "\t".join([r[0], *r[1]])),
    st.lists(CELLS, min_size=7, max_size=9).map("\t".join)), "\t")


def parse(read, data: bytes):
    """``read`` a file holding ``data``: its result, or the one-line error it raised."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "labels.txt"
        path.write_bytes(data)
        try:
            return read(path)
        except AnomalyzooError as err:
            assert err.path == str(path) and "\n" not in str(err), str(err)
            return err


@FUZZ
@given(ANOMALY_FILES)
def test_fuzz_anomalies_csv(data):
    spans = parse(annotations.read_anomalies, data)
    if isinstance(spans, AnomalyzooError):
        return
    for s in spans:
        assert 0 <= s.start <= s.end and s.video and s.type not in ("", NORMAL)
    for video in {s.video for s in spans}:
        labels, types = annotations.label_frames(spans, video, np.arange(0, 50, 3))
        assert ((labels == 1) == (types != NORMAL)).all()


@FUZZ
@given(PHASE_FILES)
def test_fuzz_phase_file(data):
    phases = parse(annotations.read_phases, data)
    if not isinstance(phases, AnomalyzooError):
        assert set(phases.tolist()) <= set(annotations.CHOLEC80_PHASES)


@FUZZ
@given(TOOL_FILES)
def test_fuzz_tool_file(data):
    tools = parse(annotations.read_tools, data)
    if not isinstance(tools, AnomalyzooError):
        frames, presence = tools
        assert len(frames) == len(presence) and set(presence.ravel().tolist()) <= {0, 1}


def encoded_image(shape: tuple[int, int, int], dtype: str, ext: str) -> bytes:
    img = np.random.default_rng(0).integers(0, 255, shape).astype(dtype)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


VALID_IMAGES = st.one_of(
    st.builds(encoded_image, st.tuples(st.integers(1, 40), st.integers(1, 40), st.sampled_from([1, 3, 4])),
              st.sampled_from(["uint8", "uint16"]), st.just(".png")),
    st.builds(encoded_image, st.tuples(st.integers(1, 40), st.integers(1, 40), st.just(3)),
              st.just("uint8"), st.sampled_from([".jpg", ".bmp", ".tiff", ".webp"])))
IMAGES = often(VALID_IMAGES, st.one_of(st.binary(max_size=64),
                                       st.builds(lambda b, n: b[:n], VALID_IMAGES, st.integers(0, 200))))
NAMES = st.text(st.characters(blacklist_categories=["Cs", "Cc"], blacklist_characters="/\\\x00"),
                min_size=1, max_size=8).filter(lambda n: n not in (".", ".."))
FILES = st.lists(st.tuples(NAMES, st.sampled_from([*IMAGE_EXTENSIONS, ".PNG", ".txt"]), IMAGES),
                 min_size=1, max_size=4)
FRACTION = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0]))


@FUZZ
@given(normal=FILES, anomalous=st.dictionaries(often(NAMES, st.just(NORMAL)), FILES, max_size=2),
       fractions=st.one_of(st.none(), st.fixed_dictionaries(
           {"train": FRACTION, "calib": FRACTION, "test": FRACTION})),
       seed=st.one_of(st.integers(-2, 3), st.integers(0, 2**70)), stride=st.integers(1, 3))
def test_fuzz_folder_source(normal, anomalous, fractions, seed, stride):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "imgs"
        for folder, files in [("normal", normal)] + [(f"anomalous/{k}", f) for k, f in anomalous.items()]:
            (root / folder).mkdir(parents=True, exist_ok=True)
            for name, ext, content in files:
                (root / folder / f"{name}{ext}").write_bytes(content)
        overrides = {"seed": seed, "stride": stride, "image_size": 8}
        if fractions is not None:
            overrides["split_fractions"] = fractions
        try:
            splits = build_splits(data_cfg("folder", Path(tmp) / "cache", root=str(root), **overrides))
        except AnomalyzooError as err:
            assert "\n" not in err.message, str(err)
            return
        assert len(splits["train"]) >= 1
        for fs in splits.values():
            assert fs.frames.shape[1:] == (8, 8, 3) and ((fs.labels == 1) == (fs.types != NORMAL)).all()


@pytest.mark.parametrize("overrides, key", [  # what the fuzzer found, as plain cases
    ({"split_fractions": {"train": float("nan"), "calib": 0.5, "test": 0.5}}, "data.split_fractions"),
    ({"split_fractions": {"train": 1.0, "tset": 0.5}}, "data.split_fractions"),
    ({"seed": -1}, "data.seed"),
    ({"stride": 1.5}, "data.stride"),
])
def test_bad_folder_settings_name_the_key(tmp_path, overrides, key):
    (tmp_path / "imgs" / "normal").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "imgs" / "normal" / "a.png"), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(AnomalyzooError, match=key):
        build_splits(data_cfg("folder", tmp_path / "cache", root=str(tmp_path / "imgs"), **overrides))
