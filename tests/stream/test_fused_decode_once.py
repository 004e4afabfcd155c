"""The stream prepares a fused detector's frames once for all its members: each kept frame is
decoded once and resized once (the fused size; a smaller member area-averages that input, and
a model=focus member reads the native focus measured on the same decoded frame)."""
import pytest
from conftest import train_tiny
from helpers.streams import read_jsonl, stream_run

from anomalyzoo.stream import source as stream_source


@pytest.fixture(scope="module")
def fused_three_sizes(tiny_saras, tmp_path_factory):
    """A fused fit of members at 16 and 32 px and a focus member, trained by the fused run."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("fused_once"), "model=fused",
                      "model.input_size=32",
                      "model.members=[{model: tiny_ae, overrides: ['model.input_size=16']}, "
                      "{model: colorhist, overrides: ['model.input_size=32']}, {model: focus, overrides: ['model.input_size=32']}]")


def test_each_kept_frame_is_decoded_and_preprocessed_once_for_every_member(
        fused_three_sizes, tiny_saras, tmp_path, monkeypatch):
    calls = {"decode": 0, "preprocess": 0, "focus": 0}

    def counted(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    class CountedCapture:
        """The reader's capture, its retrieve() (the one decode of a kept frame) counted."""

        def __init__(self, cap):
            self.cap, self.retrieve = cap, counted("decode", cap.retrieve)

        def __getattr__(self, name):
            return getattr(self.cap, name)

    real_open = stream_source.open_capture

    def open_capture(*args, **kwargs):
        cap, *rest = real_open(*args, **kwargs)
        return (CountedCapture(cap), *rest)

    monkeypatch.setattr(stream_source, "open_capture", open_capture)
    monkeypatch.setattr(stream_source, "preprocess_frame",
                        counted("preprocess", stream_source.preprocess_frame))
    monkeypatch.setattr(stream_source, "focus_measure",
                        counted("focus", stream_source.focus_measure))
    stream_run(fused_three_sizes, tiny_saras / "test" / "test_2.mp4", tmp_path / "s",
               "stream.smoothing=none")
    scored = len(read_jsonl(tmp_path / "s" / "stream.jsonl"))
    assert scored > 0
    # three members at two sizes and a native measure: one decode, one resize, one measure each
    assert calls == {"decode": scored, "preprocess": scored, "focus": scored}
