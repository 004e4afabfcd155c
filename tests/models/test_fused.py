"""``model=fused``: members from finished runs, normalised on calibration normals only, one
self-contained run that re-scores without its members."""
import json
import shutil

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import compose_cfg, train_tiny
from helpers.streams import scores_csv

from anomalyzoo.data import build_splits
from anomalyzoo.engine.build import load_system
from anomalyzoo.tasks import run
from anomalyzoo.errors import AnomalyzooError
from anomalyzoo.registry import FUSION_RULES
from anomalyzoo.runs.rundir import RunDir


@pytest.fixture(scope="module")
def fused_run(tiny_saras, tmp_path_factory):
    """A fused fit that trains its two members itself, into its own members/."""
    return train_tiny(tiny_saras, tmp_path_factory.mktemp("fused"), "model=fused",
                      "model.input_size=32", "trainer.precision=32-true",
                      "model.members=[{model: tiny_ae}, {model: colorhist, two_sided: true, "
                      "overrides: ['model.input_size=32']}]")


def test_fused_fits_on_calibration_normals_and_rescores_without_its_members(fused_run, tmp_path):
    fused = fused_run
    members = sorted((fused / "members").iterdir())
    assert [m.name for m in members] == ["0_tiny_ae", "1_colorhist"]
    rows = json.loads((fused / "metrics.json").read_text())["members"]
    assert [(r["model"], r["score"]) for r in rows] == [("tiny_ae", "rmse"), ("colorhist", "rmse")]
    assert all(r["auroc"] is not None for r in rows)  # each member's own result: the ablation
    saved = RunDir(fused).config().model
    assert [m.model.name for m in saved.members] == ["tiny_ae", "colorhist"]
    assert saved.members[0].score.name == "rmse" and saved.members[1].two_sided

    net = load_system(RunDir(fused)).net
    splits = build_splits(RunDir(fused).config().data)
    calib = torch.stack([splits["calib"][i]["image"] for i in range(len(splits["calib"]))])
    with torch.no_grad():
        raw, z = net.member_errors(calib), net.z_scores(calib)
    # each member's robust z is centred on the calibration frames: their median is 0; the
    # two-sided member enters as |z|
    signed = (raw - net.center) / net.scale
    np.testing.assert_allclose(signed.median(0).values.numpy(), 0.0, atol=1e-4)
    torch.testing.assert_close(z, torch.stack([signed[:, 0], signed[:, 1].abs()], 1))
    assert torch.all(net.scale > 0)
    # max_z: the fused error is the larger z of the two members
    with torch.no_grad():
        np.testing.assert_allclose(net.frame_errors(calib).numpy(), z.amax(1).numpy(), rtol=1e-6)

    stage = scores_csv(fused)
    shutil.rmtree(fused / "members")  # the fused run's config and checkpoint carry everything
    retested = run(compose_cfg(["task=test", f"from_run={fused}", "infer.path=eager",
                                f"run_dir={tmp_path / 'test'}", "bootstrap.resamples=0"]))
    assert retested["params"]["infer_path"] == "eager"
    again = scores_csv(tmp_path / "test")
    assert again.keys() == stage.keys()
    np.testing.assert_allclose([again[k] for k in stage], list(stage.values()), rtol=1e-4)
    assert json.loads((fused / "metrics.json").read_text())["params"]["model"] == "fused"


def test_the_learned_rule_counts_correlated_members_once():
    rule = FUSION_RULES.get("gauss_z")(2)
    g = torch.Generator().manual_seed(0)
    a = torch.randn(4000, generator=g)
    rule.fit(torch.stack([a, a + 0.05 * torch.randn(4000, generator=g)], 1))
    # both members up by 3: one anomaly seen twice; one member up by 3 alone: they disagree,
    # which two near-copies never do on normal frames
    both, one = rule(torch.tensor([[3.0, 3.0], [3.0, 0.0]]))
    assert 2.5 < both < 3.5 and one > 10 * both / 3


def test_bad_members_name_the_key(trained_run, tmp_path):
    cases = [("model.members=[]", "needs a list of finished run directories"),
             (f"model.members=[{{run: {trained_run}, weight: 2}}]", "unknown member key 'weight'"),
             (f"model.members=[{tmp_path / 'gone'}]", "run directory does not exist"),
             (f"model.members=[{trained_run}]", "sees 32 px frames, which do not divide the "
                                                "fused model's 48")]
    for override, message in cases:
        size = "model.input_size=48" if "48" in message else "model.input_size=32"
        with pytest.raises(AnomalyzooError, match=message) as err:
            from anomalyzoo.models.zoo import build_network

            build_network(compose_cfg(["model=fused", size, override]).model)
        assert str(err.value.key).startswith("model.members")


def test_a_smaller_member_sees_the_frame_area_averaged_to_its_size(trained_run):
    from anomalyzoo.models.zoo import build_network

    net = build_network(compose_cfg(["model=fused", "model.input_size=64",
                                     f"model.members=[{trained_run}]"]).model)
    member = net.members[0]
    assert member.shrink == 2
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(member.errors(x),
                                   member.score_fn(member.net(F.avg_pool2d(x, 2)), F.avg_pool2d(x, 2)))


def test_the_fused_run_exports_and_streams_as_its_test_stage(fused_run, tiny_saras, tmp_path):
    from helpers.streams import VIDEO, export_run, read_jsonl, stage_of, stream_run

    export = export_run(fused_run, tmp_path / "export")
    meta = json.loads((export / "export.json").read_text())
    assert meta["io"]["output"] == "errors"
    assert [m["model"]["name"] for m in meta["model"]["members"]] == ["tiny_ae", "colorhist"]
    # the export's weights.pt rebuilt on eager (each member's own ONNX graph from an export:
    # tests/deploy/test_fused_paths.py)
    stream_run(export, tiny_saras / "test" / f"{VIDEO}.mp4", tmp_path / "eager", "infer.path=eager",
               "stream.smoothing=none")
    rows = read_jsonl(tmp_path / "eager" / "stream.jsonl")
    errors, labels = stage_of(fused_run)
    assert sorted(r["frame"] for r in rows) == sorted(errors)
    # z-scores sit around 0, so the tolerance is absolute where they are small (files round
    # to 1e-6)
    got, want = np.array([r["error"] for r in rows]), np.array([errors[r["frame"]] for r in rows])
    assert np.all(np.abs(got - want) <= 1e-5 * np.maximum(1.0, np.abs(want)))
    assert [r["label"] for r in rows] == [labels[r["frame"]] for r in rows]


@pytest.mark.parametrize("precision", ["32-true", "bf16-mixed"])
def test_a_member_trains_at_the_forced_precision_and_the_fusion_scores_in_fp32(
        precision, tiny_saras, tmp_path):
    """Either kind of CPU: the member follows trainer.precision (bf16 is emulated, and tiny,
    where the CPU has no native bf16); the fused model scores in fp32 whatever it is."""
    fused = train_tiny(tiny_saras, tmp_path, "model=fused", "model.input_size=32",
                       f"trainer.precision={precision}", "model.members=[{model: tiny_ae}]")
    member = json.loads((fused / "members" / "0_tiny_ae" / "metrics.json").read_text())
    assert member["params"]["precision"] == precision
    metrics = json.loads((fused / "metrics.json").read_text())
    assert metrics["params"]["infer_path"] == "eager" and metrics["auroc"] is not None
    assert np.isfinite(list(scores_csv(fused).values())).all()
