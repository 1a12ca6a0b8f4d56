"""The example plugin package (``examples/plugin``) as a wheel, for ``test_plugins.py``.

The wheel holds the example's module and entry points as they are, plus a broken task plugin
whose module fails to import, so that the test sees a package's failing plugin reported.
It is written by hand (a zip with its metadata), so that installing it needs no build backend.
"""

from __future__ import annotations

import base64
import hashlib
import tomllib
import zipfile
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "plugin"
MODULE = "uqd_example_plugin"

BROKEN_SOURCE = '''\
"""A plugin whose import fails."""

raise ImportError("the example's broken module")
'''


def _entry_points(project: dict) -> str:
    groups = dict(project["entry-points"])
    groups["uqdbench.tasks"] = {**groups["uqdbench.tasks"], "broken": f"{MODULE}_broken:nothing"}
    lines = []
    for group, points in groups.items():
        lines += [f"[{group}]", *(f"{name} = {value}" for name, value in points.items()), ""]
    return "\n".join(lines)


def _record_line(path: str, data: bytes) -> str:
    digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
    return f"{path},sha256={digest},{len(data)}"


def build_wheel(directory: Path) -> tuple[Path, str]:
    """Writes the example plugin's wheel into ``directory``: its path and the package name."""
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    name, version = project["name"], project["version"]
    info = f"{MODULE}-{version}.dist-info"
    files = {
        f"{MODULE}/__init__.py": (EXAMPLE / MODULE / "__init__.py").read_bytes(),
        f"{MODULE}_broken/__init__.py": BROKEN_SOURCE.encode(),
        f"{info}/METADATA": f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n".encode(),
        f"{info}/WHEEL": (
            b"Wheel-Version: 1.0\nGenerator: uqdbench-tests\nRoot-Is-Purelib: true\n"
            b"Tag: py3-none-any\n"
        ),
        f"{info}/entry_points.txt": _entry_points(project).encode(),
    }
    record = [_record_line(path, data) for path, data in files.items()] + [f"{info}/RECORD,,"]
    files[f"{info}/RECORD"] = ("\n".join(record) + "\n").encode()
    wheel = directory / f"{MODULE}-{version}-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as archive:
        for path, data in files.items():
            archive.writestr(path, data)
    return wheel, name
