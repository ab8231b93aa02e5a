"""The layers of docs/ARCHITECTURE.md, as import-linter checks them (pyproject.toml)."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess:
    return subprocess.run([str(LINT), "--no-cache"], cwd=tree, capture_output=True, text=True,
                          env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})


def test_the_package_keeps_its_layers():
    result = _lint(ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Contracts: 4 kept, 0 broken." in result.stdout


@pytest.mark.parametrize(("module", "line", "contract"), [
    ("cranegw/core/scurve.py", "import cranegw.gateway", "cranegw is layered"),
    ("cranegw/protocol/crc.py", "import cranegw.io.bus", "cranegw is layered"),
    ("sim_drive/faults.py", "import cranegw.log.reader", "the simulated drive uses the core"),
    ("cranegw/analysis/replay.py", "import sim_drive.node", "only the command line imports the simulated drive"),
    ("cranegw/log/encoding.py", "import cranegw.log.reader", "no cycles between the modules of a package"),
])
def test_a_wrong_import_breaks_a_contract(tmp_path, module, line, contract):
    for name in ("cranegw", "sim_drive", "pyproject.toml"):
        source = ROOT / name
        if source.is_dir():
            shutil.copytree(source, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(source, tmp_path / name)
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    result = _lint(tmp_path)
    assert result.returncode != 0
    assert f"{contract}" in result.stdout and "BROKEN" in result.stdout, result.stdout
