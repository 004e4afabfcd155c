"""Both notebooks run top to bottom at tiny size (nbclient), on fixture data."""
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from conftest import deadline
from helpers.sweeps import run_tiny_sweep, tiny_data_overrides

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"
pytestmark = pytest.mark.slow  # each notebook runs in a fresh kernel; the second needs the sweep


def execute(name: str, cwd: Path, monkeypatch, **env: str) -> nbformat.NotebookNode:
    """Run a notebook in a fresh kernel that inherits ``env``; a failing cell raises."""
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # tiny tensors: see helpers.sweeps.ENV
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(nb, timeout=int(deadline(300)), kernel_name="python3",
                   resources={"metadata": {"path": str(cwd)}}).execute()
    return nb


def outputs(nb, kind: str) -> list:
    found = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if kind == "text" and out.get("name") == "stdout":
                found.append(out["text"])
            elif kind in out.get("data", {}):
                found.append(out["data"][kind])
    return found


def test_quickstart_trains_plots_errors_and_reconstructions(tmp_path, tmp_path_factory, monkeypatch):
    # The session's fixture data and frame cache, shared with test_sweep.
    overrides = [*tiny_data_overrides(tmp_path_factory.getbasetemp()), "trainer.max_epochs=1"]
    nb = execute("quickstart.ipynb", tmp_path, monkeypatch, ANOMALYZOO_NB_WORK_DIR=str(tmp_path),
                 ANOMALYZOO_NB_OVERRIDES=" ".join(overrides[1:]))  # the notebook picks the model
    text = "".join(outputs(nb, "text"))
    assert "auroc:" in text and "threshold: {'name': 'dual'" in text
    assert (tmp_path / "quickstart" / "metrics.json").is_file()
    # 2 error-over-time plots (one per test video) + 3 reconstruction grids (normal, bleeding, smoke)
    assert len(outputs(nb, "image/png")) == 5


@pytest.fixture(scope="session")
def sweep(tmp_path_factory) -> Path:
    return run_tiny_sweep(tmp_path_factory.getbasetemp())


def test_ablation_analysis_reads_a_sweep_summary(sweep, tmp_path, monkeypatch):
    nb = execute("ablation_analysis.ipynb", tmp_path, monkeypatch,
                 ANOMALYZOO_SUMMARY=str(sweep / "summary.csv"))
    text = "".join(outputs(nb, "text"))
    assert "8 runs from" in text and "6 of 8 runs did not finish" in text
    assert "unknown skip style 'bogus'" in text
    (table,) = outputs(nb, "text/markdown")
    assert "| residual | 0.001 | 2/2 |" in table and "| bogus | 1e+30 | 0/2 | — |" in table
    assert len(outputs(nb, "image/png")) == 1  # the per-type F1 heatmap
