"""Serve the viewer page and a runtime scene over local HTTP.

Layout of the served site (all on 127.0.0.1):

==================  ===============================================================
``/``               the page, ``sushi_prt/viewer/static/index.html``
``/static/PATH``    ``sushi_prt/viewer/static/PATH`` (the page's ES modules, vendored three.js)
``/scene/PATH``     the export folder: ``/scene/scene.glb``, ``/scene/textures/...``
==================  ===============================================================

Anything else, or a path that leaves its folder, is 404. Responses carry ``Cache-Control:
no-store`` (a re-export is seen on reload) and the MIME types module scripts need
(``text/javascript``).

:func:`export_folder` finds and checks the scene before anything is served: an export folder
holds ``scene.glb``; a bake folder (``manifest.json``) is served through its ``export/``. The
GLB's 12-byte header (magic ``glTF``, version 2, length), its first chunk (JSON) and the
``SUSHI_prt`` extension are checked, so a corrupt or foreign file is an
:class:`~sushi_prt.base.errors.InputError` in the terminal, not a blank canvas.

Public names: :func:`serve`, :func:`export_folder`, :func:`check_scene_glb`, :data:`STATIC`.
"""

from __future__ import annotations

import errno
import http.server
import json
import logging
import os
import struct
import threading
import urllib.parse
from pathlib import Path

from ..base.errors import InputError, SetupError
from ..runtime.gltf import EXTENSION

__all__ = ["STATIC", "check_scene_glb", "export_folder", "serve"]

log = logging.getLogger(__name__)

STATIC = Path(__file__).resolve().parent / "static"
"""The page's files (package data, installed by ``scripts/setup.sh``)."""

_GLB_MAGIC, _JSON_CHUNK = b"glTF", 0x4E4F534A
_MIME = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".mjs": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".json": "application/json",
    ".glsl": "text/plain; charset=utf-8",
    ".vert": "text/plain; charset=utf-8",
    ".frag": "text/plain; charset=utf-8",
    ".glb": "model/gltf-binary",
    ".gltf": "model/gltf+json",
    ".bin": "application/octet-stream",
    ".exr": "image/x-exr",
    ".dds": "image/vnd-ms.dds",
    ".png": "image/png",
    ".wasm": "application/wasm",
}


def export_folder(folder: str | os.PathLike) -> Path:
    """The export folder to serve for ``folder``: itself when it holds ``scene.glb``, its
    ``export/`` for a bake folder; the GLB is checked (:func:`check_scene_glb`). An
    :class:`InputError` naming the folder and what to run otherwise."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("no such folder", file=str(folder), expected="a bake or export folder")
    if (folder / "scene.glb").is_file():
        check_scene_glb(folder / "scene.glb")
        return folder
    if (folder / "manifest.json").is_file():
        export = folder / "export"
        if not (export / "scene.glb").is_file():
            raise InputError(
                "a bake folder without a runtime scene (no export/scene.glb): run "
                f"`sushi-prt export SCENE {folder}` first",
                file=str(folder),
            )
        check_scene_glb(export / "scene.glb")
        return export
    raise InputError(
        "neither a bake folder (manifest.json) nor an export folder (scene.glb)",
        file=str(folder),
        expected="the folder of `sushi-prt bake --out` or of `sushi-prt export`",
    )


def check_scene_glb(path: str | os.PathLike) -> dict:
    """The JSON chunk of binary glTF ``path``, checked: magic, version 2, the header's length
    equal to the file's, a JSON first chunk that parses, and the ``SUSHI_prt`` extension
    (:class:`InputError` otherwise)."""
    path = Path(path)
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(20)
        if len(head) < 20 or head[:4] != _GLB_MAGIC:
            raise InputError(
                "not a binary glTF (no 'glTF' magic): a corrupt scene.glb, export it again",
                file=str(path),
            )
        version, length, chunk_length, chunk_type = struct.unpack_from("<IIII", head, 4)
        if version != 2:
            raise InputError(f"binary glTF version {version}, expected 2", file=str(path))
        if length != size:
            raise InputError(
                f"the GLB header says {length} bytes, the file has {size}: truncated or "
                "corrupt, export it again",
                file=str(path),
            )
        if chunk_type != _JSON_CHUNK or 20 + chunk_length > size:
            raise InputError("the GLB's first chunk is not its JSON", file=str(path))
        try:
            gltf = json.loads(f.read(chunk_length))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"the GLB's JSON chunk does not parse: {exc}", file=str(path)) from exc
    if not isinstance(gltf, dict) or EXTENSION not in (gltf.get("extensions") or {}):
        raise InputError(
            f"no {EXTENSION} extension: not a sushi-prt runtime scene (`sushi-prt export`)",
            file=str(path),
        )
    return gltf


def serve(
    folder: str | os.PathLike, port: int = 0, static: str | os.PathLike | None = None
) -> tuple[http.server.ThreadingHTTPServer, str]:
    """Serve the page and the runtime scene of ``folder`` (a bake or export folder) on
    127.0.0.1:``port`` (0: any free port) from a daemon thread; returns the server and the
    page's URL. Stop it with ``server.shutdown(); server.server_close()``.

    ``static`` replaces the page's folder (default :data:`STATIC`). An :class:`InputError`
    for a bad folder or scene (:func:`export_folder`) or a port in use; a
    :class:`~sushi_prt.base.errors.SetupError` when the page is not installed."""
    scene = export_folder(folder)
    static = Path(static) if static is not None else STATIC
    if not (static / "index.html").is_file():
        raise SetupError(
            f"the viewer's page is missing ({static / 'index.html'}): it is package data of "
            "sushi-prt; reinstall it (scripts/setup.sh)"
        )
    handler = _handler(static.resolve(), scene.resolve())
    try:
        server = http.server.ThreadingHTTPServer(("127.0.0.1", int(port)), handler)
    except OSError as exc:
        if exc.errno in (errno.EADDRINUSE, errno.EACCES):
            raise InputError(
                f"port {port} is in use (or not allowed): {exc.strerror}",
                field="--port",
                expected="a free port, or 0 for any free port",
            ) from exc
        raise
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, name="sushi-prt-viewer", daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    log.info("serving %s and %s at %s", static, scene, url)
    return server, url


def _handler(static: Path, scene: Path):
    class Handler(http.server.BaseHTTPRequestHandler):
        """GET/HEAD of the three roots (module docstring)."""

        def do_GET(self) -> None:  # noqa: N802 (http.server's name)
            self._send(body=True)

        def do_HEAD(self) -> None:  # noqa: N802
            self._send(body=False)

        def _send(self, body: bool) -> None:
            if self.path == "/favicon.ico":  # browsers ask; a 404 would be a console error
                self.send_response(204)
                self.end_headers()
                return
            path = self._file()
            if path is None:
                self.send_error(404, "not found")
                return
            data = path.read_bytes()
            self.send_response(200)
            self.send_header("Content-Type", _MIME.get(path.suffix, "application/octet-stream"))
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            if body:
                self.wfile.write(data)

        def _file(self) -> Path | None:
            route = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path)
            if route in ("/", "/index.html"):
                root, rest = static, "index.html"
            elif route.startswith("/static/"):
                root, rest = static, route[len("/static/") :]
            elif route.startswith("/scene/"):
                root, rest = scene, route[len("/scene/") :]
            else:
                return None
            path = (root / rest).resolve()
            if not path.is_relative_to(root) or not path.is_file():
                return None
            return path

        def log_message(self, format: str, *args) -> None:  # noqa: A002 (http.server's name)
            log.debug("%s %s", self.address_string(), format % args)

    return Handler
