"""Exit 0 when the importable igavox is this checkout's code (same files), else 1.

``--requirements EXTRA`` prints the core and EXTRA requirements of pyproject.toml
instead, one per line (to install them without reinstalling igavox itself).
"""

from __future__ import annotations

import filecmp
import importlib.util
import os
import sys
import tomllib

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC = os.path.join(ROOT, "src", "igavox")


def _files(top: str) -> set[str]:
    out = set()
    for d, dirs, files in os.walk(top):
        dirs[:] = [x for x in dirs if x != "__pycache__"]
        for f in files:
            if not f.endswith((".pyc", ".nbi", ".nbc")):
                out.add(os.path.relpath(os.path.join(d, f), top))
    return out


def installed_is_checkout() -> bool:
    spec = importlib.util.find_spec("igavox")
    if spec is None or spec.origin is None:
        return False
    installed = os.path.dirname(os.path.abspath(spec.origin))
    if os.path.samefile(installed, SRC):       # an editable install of this checkout
        return True
    mine, theirs = _files(SRC), _files(installed)
    if mine != theirs:
        return False
    return all(filecmp.cmp(os.path.join(SRC, f), os.path.join(installed, f), shallow=False)
               for f in mine)


def requirements(extra: str) -> list[str]:
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        project = tomllib.load(fh)["project"]
    return list(project["dependencies"]) + list(project["optional-dependencies"][extra])


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--requirements":
        print("\n".join(requirements(sys.argv[2])))
        sys.exit(0)
    sys.exit(0 if installed_is_checkout() else 1)
