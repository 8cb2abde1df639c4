"""`import metadeform` stays light; optional dependencies fail on use with the extra to install.

pyproject.toml's extras are checked against the code: every ``require(module, feature, install)``
names, as ``pip install 'metadeform[EXTRA]'``, an extra that brings the module's distribution.
"""

import ast
import pathlib
import re
import subprocess
import sys
import textwrap
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: The distribution that brings each optional module metadeform imports (by its top-level name).
DISTRIBUTION = {
    "PIL": "pillow",
    "copclib": "copclib",
    "distributed": "dask",  # dask[distributed]
    "fsspec": "fsspec",
    "imageio": "imageio",
    "imageio_ffmpeg": "imageio-ffmpeg",
    "laspy": "laspy",
    "open3d": "open3d",
    "pye57": "pye57",
    "pymeshlab": "pymeshlab",
    "pypcd4": "pypcd4",
    "pyproj": "pyproj",
    "rich": "rich",
    "scipy": "scipy",
    "tomli_w": "tomli-w",
    "trimesh": "trimesh",
    "viser": "viser",
}
#: The MeshLab adapter is a distribution of its own, on no index: installed from its folder.
PLUGIN_INSTALL = "pip install ./plugins/meshlab"
HEAVY = sorted({*DISTRIBUTION, "dask", "lazrs", "s3fs", "metadeform_meshlab"})
#: The plugin's face (it imports the plugin), the CLI's entry, the Blender bench's worker script.
NOT_IMPORTED = ("metadeform.meshlab", "metadeform.__main__", "metadeform.bench._blender_worker")


def _extras() -> dict[str, set[str]]:
    """Each extra of pyproject.toml -> the distributions it brings (self-references expanded)."""
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]

    def expand(name: str) -> set[str]:
        out: set[str] = set()
        for req in table[name]:
            m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*(?:\[([^\]]*)\])?", req)
            assert m, f"extra {name}: cannot read {req!r}"
            dist = m.group(1).lower().replace("_", "-")
            if dist == "metadeform":
                for sub in (m.group(2) or "").split(","):
                    out |= expand(sub.strip())
            else:
                out.add(dist)
        return out

    return {name: expand(name) for name in table}


def _require_calls():
    """(file, line, module, install) of every require() call of the package and its Open3D plugins."""
    files = sorted((ROOT / "metadeform").rglob("*.py")) + sorted((ROOT / "plugins" / "open3d").glob("*.py"))
    for path in files:
        text = path.read_text()
        if "require(" not in text:
            continue
        tree = ast.parse(text, str(path))
        constants = {
            t.id: node.value.value
            for node in tree.body
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Constant)
            for t in node.targets
            if isinstance(t, ast.Name)
        }
        for node in ast.walk(tree):
            if not isinstance(node, ast.Call):
                continue
            func = node.func
            name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
            if name != "require" or len(node.args) < 3:
                continue
            module, install = node.args[0], node.args[2]
            assert isinstance(module, ast.Constant), f"{path}:{node.lineno}: require() of a computed module name"
            if isinstance(install, ast.Name):
                install = ast.Constant(constants.get(install.id))
            assert isinstance(install, ast.Constant), f"{path}:{node.lineno}: require() of a computed install hint"
            yield path.relative_to(ROOT), node.lineno, module.value, install.value


def test_every_require_names_the_extra_that_brings_its_module():
    extras = _extras()
    calls = list(_require_calls())
    assert len(calls) > 30  # the scan finds them (about 50)
    wrong = []
    for path, line, module, install in calls:
        top = module.split(".")[0]
        if top == "metadeform_meshlab":
            ok = install == PLUGIN_INSTALL
        else:
            m = re.fullmatch(r"pip install 'metadeform\[(\w+)\]'", install or "")
            ok = bool(m) and top in DISTRIBUTION and DISTRIBUTION[top] in extras.get(m.group(1), set())
        if not ok:
            wrong.append(f"{path}:{line}: require({module!r}, ..., {install!r})")
    assert not wrong, "\n".join(wrong)


def test_extras_are_bounded_above_and_all_holds_every_extra():
    table = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    for req in table["dependencies"] + [r for reqs in table["optional-dependencies"].values() for r in reqs]:
        if not req.startswith("metadeform["):
            assert "<" in req or "==" in req, f"{req}: no upper bound"
    extras = _extras()
    assert set().union(*(v for k, v in extras.items() if k not in ("all", "dev"))) == extras["all"]
    assert table["dependencies"] == ["numpy>=1.22,<3"]


def test_constraints_pin_every_requirement_within_its_bounds():
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    from packaging.version import Version

    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[canonicalize_name(name)] = Version(version)
    reqs = []
    for toml in (ROOT / "pyproject.toml", ROOT / "plugins" / "meshlab" / "pyproject.toml"):
        meta = tomllib.loads(toml.read_text())
        reqs += meta["build-system"]["requires"] + meta["project"]["dependencies"]
        reqs += [r for rs in meta["project"].get("optional-dependencies", {}).values() for r in rs]
    checked = 0
    for text in reqs:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        if name in ("metadeform", "metadeform-meshlab"):
            continue
        assert name in pins, f"{text}: not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), f"{text}: constraints.txt pins {pins[name]}"
        checked += 1
    assert checked > 25


def test_import_is_light(tmp_path):
    # every module of the package but those that run something or need what they name
    code = textwrap.dedent(
        f"""
        import importlib, pkgutil, sys
        import metadeform
        for m in pkgutil.walk_packages(metadeform.__path__, "metadeform."):
            if m.name not in {NOT_IMPORTED!r}:
                importlib.import_module(m.name)
        heavy = sorted(m for m in {HEAVY!r} if m in sys.modules)
        print(heavy)
        sys.exit(1 if heavy else 0)
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_missing_dependency_message(monkeypatch):
    import metadeform
    from metadeform.errors import MissingDependencyError, require

    monkeypatch.setitem(sys.modules, "open3d", None)  # makes `import open3d` fail
    with pytest.raises(
        MissingDependencyError,
        match=r"^metadeform.open3d needs the optional dependency 'open3d', which is not installed \(.*\); "
        r"install it with: pip install 'metadeform\[open3d\]'$",
    ):
        require("open3d", "metadeform.open3d", "pip install 'metadeform[open3d]'")
    assert isinstance(MissingDependencyError("x"), ImportError)
    assert metadeform.MissingDependencyError is MissingDependencyError


# What each missing module does where it is first used: one line naming the extra. In one fresh
# interpreter, each case with the module (and its submodules) None in sys.modules, so that importing
# it fails; s3fs first, before fsspec's registry holds its file system.
MISSING = [
    ("s3fs", "from metadeform.batch.storage import filesystem; filesystem('s3://bucket/scans')", "s3"),
    ("rich", "from metadeform.batch.progress import RichDisplay; import io; RichDisplay(io.StringIO())", "batch"),
    ("rich", "from metadeform.animate import _progress; _progress(True, 3)", "render"),
    ("fsspec", "from metadeform.batch.storage import filesystem; filesystem('s3://bucket/scans')", "batch"),
    ("distributed", "from metadeform.batch.cluster import connect; connect('tcp://127.0.0.1:9')", "batch"),
    ("scipy", "from metadeform.fit import auto_radius as a; import numpy as n; a(n.eye(3), n.eye(3))", "solve"),
    ("PIL", "from metadeform.gallery import fields; fields.label(__import__('numpy').zeros((4, 4, 3)), 'x')", "render"),
    ("laspy", "import metadeform.io as io; open('x.las', 'wb').write(b'LASF' + bytes(400)); io.read('x.las')", "scans"),
    ("pyproj", "import metadeform.crs as c; c._pyproj()", "scans"),
    ("viser", "from metadeform.edit import Editor; Editor('scan.npy')", "edit"),
]

_PROBE = """
import sys
from metadeform.errors import MissingDependencyError
for module, code in CASES:
    saved = {k: v for k, v in sys.modules.items() if k == module or k.startswith(module + ".")}
    sys.modules.update(dict.fromkeys([*saved, module]))
    try:
        exec(code)
        print("no error")
    except MissingDependencyError as exc:
        print(str(exc).replace(chr(10), "<newline>"))
    sys.modules.update(saved)
    if module not in saved:
        del sys.modules[module]
"""


def test_a_missing_module_names_its_extra(tmp_path):
    cases = [(module, code) for module, code, _ in MISSING]
    script = f"CASES = {cases!r}\n" + _PROBE
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    lines = r.stdout.splitlines()
    assert r.returncode == 0 and len(lines) == len(MISSING), r.stdout + r.stderr
    wrong = [
        f"{module}: {line}"
        for (module, _, extra), line in zip(MISSING, lines)
        if f"pip install 'metadeform[{extra}]'" not in line or "<newline>" in line
    ]
    assert not wrong, "\n".join(wrong)


def test_stubs_and_core_are_installed():
    import importlib.resources as res

    files = {p.name for p in res.files("metadeform._core").iterdir()}
    assert "_ext.pyi" in files and "py.typed" in files
    assert any(n.startswith("_ext.") and n.endswith(".so") for n in files)
