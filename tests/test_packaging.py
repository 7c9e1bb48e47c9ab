"""The wheel: built from the checkout, installed into a fresh venv, run from outside the checkout."""

import json
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*cmd, cwd):
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def source_tree(dest: Path) -> Path:
    """The checkout's files (tracked and not ignored) copied to ``dest``: an in-tree build would
    leave build/ behind, and a stale build/ could put removed modules into the wheel."""
    files = run("git", "ls-files", "--cached", "--others", "--exclude-standard", "-z", cwd=ROOT).split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def test_a_wheel_installs_into_a_fresh_venv_and_finds_its_car(tmp_path):
    pip = (sys.executable, "-m", "pip")
    src = source_tree(tmp_path / "src")
    run(*pip, "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", "dist", src, cwd=tmp_path)
    wheel = next((tmp_path / "dist").glob("mjx_vehicle-*.whl"))
    run(sys.executable, "-m", "venv", "--without-pip", "venv", cwd=tmp_path)
    python = tmp_path / "venv" / "bin" / "python"
    run(*pip, "--python", python, "install", "-q", "--no-deps", "--no-index", wheel, cwd=tmp_path)
    # the dependencies (torch, mujoco, …) come from this environment's site-packages, appended after the
    # venv's own, so the installed wheel — not the checkout — provides mjx_vehicle, controllers, experiments
    site = Path(run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp_path).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    where = run(python, "-c", "import mjx_vehicle.plants.mjcf as m; print(m.__file__, m.DEFAULT_XML)", cwd=tmp_path)
    assert str(ROOT) not in where and str(site) in where
    mjx = tmp_path / "venv" / "bin" / "mjx-vehicle"
    run(mjx, "run", "--plant", "mujoco-car", "--duration", "2", "--set=mppi.num_samples=64", "--out", "r", cwd=tmp_path)
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert not metrics["failed"] and metrics["steps"] == 40


def test_every_package_of_the_source_tree_is_in_the_wheel():
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    on_disk = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("mjx_vehicle", "controllers", "experiments")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert on_disk | {"mjx_vehicle.models"} == listed
