"""A fused fit that trains its members decodes each source once for every size, and fits its
closed-form members from one pass over their training frames, into the runs separate fits
would write."""
import threading
from collections import Counter
from pathlib import Path

import pytest
import torch
from conftest import train_tiny
from helpers.streams import scores_csv

from anomalyzoo.data import video as video_io
from anomalyzoo.data.frameset import FrameSet
from anomalyzoo.models.weights import load_checkpoint
from anomalyzoo.runs.rundir import RunDir

# every choice fixed, so that runs made apart are comparable bit for bit
FIXED = ("trainer.precision=32-true", "fast.channels_last=false", "threads=1")
MEMBERS = {"0_tiny_ae": ("model=tiny_ae", "model.input_size=16"),
           "1_colorhist": ("model=colorhist", "model.input_size=32"),
           "2_colorhist": ("model=colorhist", "model.input_size=32", "model.space=rgb")}
FUSED = ("model=fused", "model.input_size=32",
         "model.members=[{model: tiny_ae, overrides: ['model.input_size=16']}, "
         "{model: colorhist, overrides: ['model.input_size=32']}, "
         "{model: colorhist, overrides: ['model.input_size=32', 'model.space=rgb']}]")


@pytest.fixture(scope="module")
def counted_fused(tiny_saras, tmp_path_factory):
    """The fused fit on a fresh cache, counting each video's decodes and each training frame
    read at 32 px (colorhist's size; tiny_ae reads its own at 16 px)."""
    decodes, reads, lock = Counter(), Counter(), threading.Lock()
    iter_frames, getitem = video_io.iter_frames, FrameSet.__getitem__

    def counting_decode(path, *args, **kwargs):
        with lock:
            decodes[Path(path).stem] += 1
        return iter_frames(path, *args, **kwargs)

    def counting_read(self, i):
        item = getitem(self, i)
        if str(self.videos[i]).startswith("clip_") and item["image"].shape[-1] == 32:
            reads[(str(self.videos[i]), int(self.frame_index[i]))] += 1
        return item

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(video_io, "iter_frames", counting_decode)
        mp.setattr(FrameSet, "__getitem__", counting_read)
        run = train_tiny(tiny_saras, tmp_path_factory.mktemp("fused_pass"), *FUSED, *FIXED)
    return run, decodes, reads


def test_each_source_is_decoded_once_for_every_size(counted_fused, tiny_saras):
    run, decodes, _ = counted_fused
    videos = sorted(p.stem for p in tiny_saras.rglob("*.mp4"))
    assert dict(decodes) == {v: 1 for v in videos}
    entries = Counter((p.name.split("-")[0], p.name.split("-")[1])
                      for p in (run.parent / "cache" / "frames").glob("*.npy"))
    assert entries == {(v, size): 1 for v in videos for size in ("16px", "32px")}


def test_the_closed_form_members_read_their_training_frames_once(counted_fused):
    run, _, reads = counted_fused
    n_train = _train_frames(run / "members" / "1_colorhist")
    # 32 px frames of the normal clips: the shared pass reads the train split's once, and the
    # calibration clip's are read by the test stages (each member's and the fused fit's own)
    train_reads = {k: n for k, n in reads.items() if k[0] != "clip_3"}
    assert len(train_reads) == n_train and set(train_reads.values()) == {1}


def _train_frames(member_run: Path) -> int:
    from anomalyzoo.data import build_splits

    return len(build_splits(RunDir(member_run).config().data)["train"])


@pytest.fixture(scope="module")
def separate(tiny_saras, tmp_path_factory):
    """The same members, each fitted by its own command."""
    return {name: train_tiny(tiny_saras, tmp_path_factory.mktemp(name), *overrides, *FIXED)
            for name, overrides in MEMBERS.items()}


def test_members_fitted_together_equal_members_fitted_apart(counted_fused, separate):
    run, _, _ = counted_fused
    for name, alone in separate.items():
        together = run / "members" / name
        a = load_checkpoint(together / "checkpoints" / "best.ckpt")["state_dict"]
        b = load_checkpoint(alone / "checkpoints" / "best.ckpt")["state_dict"]
        assert sorted(a) == sorted(b)
        for key in a:
            assert torch.equal(a[key], b[key]), (name, key)
        assert scores_csv(together) == scores_csv(alone)
        assert RunDir(together).metrics()["params"]["epochs"] == 1


def test_the_fused_scores_equal_a_fusion_of_separate_runs(counted_fused, separate, tiny_saras,
                                                         tmp_path):
    run, _, _ = counted_fused
    members = ", ".join(str(separate[name]) for name in MEMBERS)
    from_runs = train_tiny(tiny_saras, tmp_path, "model=fused", "model.input_size=32",
                           f"model.members=[{members}]", *FIXED)
    fused, reference = scores_csv(run), scores_csv(from_runs)
    assert len(fused) > 0 and fused == reference
