"""Copy the three.js modules the viewer page imports into ``sushi_prt/viewer/static/vendor/``.

The viewer (``sushi_prt/viewer/static/index.html``) is plain ES modules with an import map:
``three`` -> ``/static/vendor/three/build/three.module.js`` and ``three/addons/`` ->
``/static/vendor/three/examples/jsm/``. This script copies, from the npm install in
``tools/viewer/node_modules/three`` (``npm ci`` there; ``scripts/setup.sh`` runs it), the entry
modules below and every module they import by a relative path, transitively, keeping the
package's folder layout, plus three's LICENSE. The vendor folder is git-ignored and is package
data, so an install carries it and nothing is fetched at run time. Idempotent: files already
identical are left alone and stale ones are removed.

Run: ``python scripts/vendor_viewer.py`` (exit status 1 with a message when node_modules is
missing).
"""

from __future__ import annotations

import filecmp
import re
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "tools" / "viewer" / "node_modules" / "three"
VENDOR = ROOT / "sushi_prt" / "viewer" / "static" / "vendor" / "three"

ENTRIES = (
    "build/three.module.js",
    "examples/jsm/loaders/GLTFLoader.js",
    "examples/jsm/loaders/EXRLoader.js",
    "examples/jsm/controls/OrbitControls.js",
)
EXTRA = ("LICENSE", "package.json")

# static `import ... from './x.js'` / `export ... from '../y.js'` / `import './z.js'`
_RELATIVE_IMPORT = re.compile(r"""(?:from|import)\s*['"](\.{1,2}/[^'"]+)['"]""")


def module_closure(package: Path, entries: tuple[str, ...]) -> list[str]:
    """The entry modules and every module they import by relative path, as paths relative to
    ``package``, sorted."""
    seen: set[str] = set()
    todo = list(entries)
    while todo:
        rel = todo.pop()
        if rel in seen:
            continue
        path = package / rel
        if not path.is_file():
            raise FileNotFoundError(f"{path} (imported by the viewer) is missing")
        seen.add(rel)
        for target in _RELATIVE_IMPORT.findall(path.read_text(encoding="utf-8")):
            resolved = (path.parent / target).resolve().relative_to(package.resolve())
            todo.append(resolved.as_posix())
    return sorted(seen)


def vendor(package: Path = PACKAGE, out: Path = VENDOR) -> list[Path]:
    """Copy the module closure and the licence into ``out``; returns the files copied or
    updated (none when everything is current)."""
    if not package.is_dir():
        raise SystemExit(
            f"vendor_viewer: {package} is missing: run scripts/setup.sh "
            "(or `npm ci` in tools/viewer)"
        )
    wanted = [*module_closure(package, ENTRIES), *EXTRA]
    changed = []
    for rel in wanted:
        src, dst = package / rel, out / rel
        if dst.is_file() and filecmp.cmp(src, dst, shallow=False):
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        changed.append(dst)
    keep = {out / rel for rel in wanted}
    for path in sorted(out.rglob("*"), reverse=True):
        if path.is_file() and path not in keep:
            path.unlink()
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    return changed


def main() -> int:
    changed = vendor()
    print(f"vendor_viewer: {len(changed)} file(s) updated in {VENDOR.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
