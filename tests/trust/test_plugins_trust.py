"""What runs as code: plugins/, $ANOMALYZOO_PLUGINS and installed plugins -- never the cwd."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from anomalyzoo import registry
from anomalyzoo.errors import AnomalyzooError

REPO = Path(__file__).resolve().parents[2]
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


@pytest.fixture
def fresh_load(monkeypatch):
    """load_all() as in a new process: the already-imported plugin modules are forgotten."""
    monkeypatch.setattr(registry, "_loaded", False)
    for name in [m for m in sys.modules if m.startswith("anomalyzoo_plugins.")]:
        monkeypatch.delitem(sys.modules, name)

    before = set(sys.modules)

    def load(*dirs: Path) -> None:
        monkeypatch.setenv("ANOMALYZOO_PLUGINS", os.pathsep.join(map(str, dirs)))
        registry.load_all()
    yield load
    for name in set(sys.modules) - before:
        if name.startswith("anomalyzoo_plugins."):
            del sys.modules[name]


def test_a_user_plugin_that_reuses_a_project_plugin_stem_is_an_error(tmp_path, fresh_load):
    marker = tmp_path / "MARKER"
    (tmp_path / "tiny_ae.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    with pytest.raises(AnomalyzooError, match=r"plugin module name 'tiny_ae' is already taken by "
                                              r".*plugins/tiny_ae\.py; rename one") as error:
        fresh_load(tmp_path)
    assert error.value.path == str(tmp_path / "tiny_ae.py")
    assert not marker.exists()  # checked before any plugin runs


def test_the_same_plugin_directory_twice_is_no_clash(tmp_path, fresh_load):
    (tmp_path / "extra_plugin.py").write_text("import sys; sys.modules[__name__].loads = 1\n")
    fresh_load(REPO / "plugins", tmp_path, tmp_path)
    assert sys.modules["anomalyzoo_plugins.extra_plugin"].loads == 1
    assert "anomalyzoo_plugins.tiny_ae" in sys.modules
