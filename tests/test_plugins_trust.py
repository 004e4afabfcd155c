"""What runs as code: plugins/, $ANOMALYZOO_PLUGINS and installed plugins -- never the cwd."""
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# The real entry point, with the composed config printed instead of run: model=tiny_ae needs
# plugins/, hydra/launcher=joblib needs the installed hydra_plugins package.
PRINT_CFG = ["model=tiny_ae", "hydra/launcher=joblib", "--cfg", "all", "-p", "hydra.launcher._target_"]


def cli(cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("ANOMALYZOO_PLUGINS", None)
    return subprocess.run([sys.executable, "-m", "anomalyzoo", *PRINT_CFG], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_hydra_plugins_in_the_current_directory_never_run(tmp_path):
    marker = tmp_path / "MARKER"
    plant = f"import pathlib; pathlib.Path({str(marker)!r}).write_text('ran')\n"
    (tmp_path / "hydra_plugins" / "evil").mkdir(parents=True)
    (tmp_path / "hydra_plugins" / "evil" / "__init__.py").write_text(plant)
    (tmp_path / "hydra_plugins" / "evil_module.py").write_text(plant)
    res = cli(tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not marker.exists(), "a hydra_plugins/ package in the cwd was imported"
    assert "JoblibLauncher" in res.stdout  # installed Hydra plugins are still scanned


def test_the_entry_point_still_runs_from_the_repo_root():
    res = cli(REPO)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "JoblibLauncher" in res.stdout
