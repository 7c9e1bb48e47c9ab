"""The wheel: built from the checkout, installed into a fresh venv, run from outside the checkout."""

import ast
import importlib.metadata
import json
import re
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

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


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the checkout."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = source_tree(tmp / "src")
    run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", "dist", src, cwd=tmp)
    return next((tmp / "dist").glob("mjx_vehicle-*.whl"))


def test_a_wheel_installs_into_a_fresh_venv_and_finds_its_car(tmp_path, wheel):
    pip = (sys.executable, "-m", "pip")
    run(sys.executable, "-m", "venv", "--without-pip", "venv", cwd=tmp_path)
    python = tmp_path / "venv" / "bin" / "python"
    run(*pip, "--python", python, "install", "-q", "--no-deps", "--no-index", wheel, cwd=tmp_path)
    # the dependencies (torch, mujoco, …) come from this environment's site-packages, appended after the
    # venv's own, so the installed wheel — not the checkout — provides mjx_vehicle, controllers, experiments
    site = Path(run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])", cwd=tmp_path).strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    where = run(python, "-c", "import mjx_vehicle.plants.mjcf as m; print(m.__file__, m.DEFAULT_XML)", cwd=tmp_path)
    assert str(ROOT) not in where and str(site) in where
    kernel = run(python, "-c", "from mjx_vehicle.plants import tyre_kernel as k; print(k.AVAILABLE)", cwd=tmp_path)
    assert kernel.strip() == "True"  # the wheel carries the compiled tyre substep (setup.py)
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


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def third_party_imports() -> dict[str, bool]:
    """Top-level name of every non-stdlib module the package imports → whether some import of it
    stands at module level outside ``try`` (so the package cannot import without it)."""
    ours = {"mjx_vehicle", "controllers", "experiments"}
    found: dict[str, bool] = {}
    for top in ours:
        for file in (ROOT / top).rglob("*.py"):
            tree = ast.parse(file.read_text())
            required = {id(n) for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))}
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0:
                    names = [node.module]
                else:
                    continue
                for name in (n.split(".")[0] for n in names):
                    if name not in sys.stdlib_module_names and name not in ours and name != "__future__":
                        found[name] = found.get(name, False) or id(node) in required
    return found


def test_every_third_party_import_is_a_declared_dependency_of_the_wheel(wheel):
    """Read from the built wheel's METADATA: a module imported at module level must be a plain
    dependency; one imported only inside a function (an optional feature: Ray, the pytorch-mppi
    cross-check) must be a dependency or in an extra."""
    with zipfile.ZipFile(wheel) as z:
        meta = z.read(next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))).decode()
    base, extra = set(), set()
    for line in meta.splitlines():
        if line.startswith("Requires-Dist:"):
            spec = line.split(":", 1)[1].strip()
            name = _normal(re.match(r"[A-Za-z0-9_.-]+", spec).group(0))
            (extra if "extra ==" in spec else base).add(name)
    distributions = importlib.metadata.packages_distributions()
    missing = []
    for module, required in sorted(third_party_imports().items()):
        dists = {_normal(d) for d in distributions.get(module, [module])}
        if not dists & (base if required else base | extra):
            missing.append(f"{module} ({'module level' if required else 'optional'}; distributions {sorted(dists)})")
    assert not missing, "imported but not declared in the wheel's metadata: " + ", ".join(missing)
    assert {"torch", "mujoco", "dm-control", "dm-env", "tqdm", "commonroad-vehicle-models"} <= base
