"""Drive the viewer page in headless Chromium: one-frame snapshots, and a session for tests.

The browser is Debian's ``chromium`` (``$SUSHI_PRT_CHROMIUM``, default ``/usr/bin/chromium``)
driven by Playwright's Python package (its own browser download is not used), launched with
:data:`CHROMIUM_ARGS`: the new headless mode, no sandbox (root in a container) and SwiftShader,
Chromium's software GL, for WebGL2 without a GPU.

The page's contract (``sushi_prt/viewer/static/``), all on ``window.sushi``:

- ``ready``: a Promise of ``{nodes, triangles, samples, shOrders, lightGroups, blends,
  maxShOrder}``; it rejects with an Error whose message the page also shows;
- ``setState({rotateDeg, rotateGroups, sunElevationDeg, groups: {name: scale},
  blend: {node: [a, b, w]}, time, exposure, camera, width, height})``: the controls, with the
  meaning of :func:`sushi_prt.runtime.relight.relight`'s ``rotate_deg``, ``rotate_groups``,
  ``group_scales``, ``blend`` and ``time``; ``camera`` is :func:`camera_state` of a
  :class:`~sushi_prt.config.scene.Camera` or ``"scene"`` (the page's scene camera);
- ``renderLinear()``: ``{width, height, data, coverage}``, ``data`` the linear RGB radiance
  ``(H, W, 3)`` row-major with row 0 at the top (numbers, or base64 float32 with ``encoding:
  'base64-float32-rgb'``), ``coverage`` ``(H, W)`` (> 0.5: a surface) or absent, empty pixels
  then NaN in ``data``;
- ``shRotation(order, m)``: the SH rotation matrix of the 3×3 rotation ``m`` (row-major, 9
  numbers), flat row-major ``(order², order²)``, the convention of
  :func:`sushi_prt.sh.basis.rotation_matrix`;
- ``stats()``: ``{frameMs, cpuLightingMs, triangles, samples, shOrder}``.

:class:`ViewerSession` serves a folder, opens the page and checks WebGL2 and ``ready``; every
console error or warning and every uncaught page error is kept in
:attr:`ViewerSession.problems`. :func:`snapshot` renders one frame and writes a PNG tone-mapped
as relight's preview (:func:`sushi_prt.runtime.relight.render_preview`: the linear image times
the exposure, clipped to [0, 1], sRGB-encoded by colour-science through
:func:`sushi_prt.base.imageio.write_png`) and the EXR beside it (``out.png`` → ``out.exr``:
linear R, G, B without the exposure, A the coverage), each written atomically; it fails on any
console problem.

Public names: :data:`CHROMIUM_ARGS`, :func:`chromium_path`, :func:`camera_state`,
:class:`ViewerSession`, :func:`snapshot`.
"""

from __future__ import annotations

import base64
import logging
import os
from pathlib import Path

import numpy as np

from ..base.errors import SetupError, SushiPrtError
from ..base.imageio import write_exr, write_png
from ..config.scene import Camera
from .server import serve

__all__ = ["CHROMIUM_ARGS", "ViewerSession", "camera_state", "chromium_path", "snapshot"]

log = logging.getLogger(__name__)

CHROMIUM_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
)
INSTALL = (
    "install Debian's chromium and Playwright's Python package: scripts/setup.sh, or "
    "`apt-get install chromium` and `pip install playwright` (set SUSHI_PRT_CHROMIUM to another "
    "Chromium executable)"
)

_WEBGL2 = """() => {
    const gl = document.createElement('canvas').getContext('webgl2');
    if (!gl) return null;
    const info = gl.getExtension('WEBGL_debug_renderer_info');
    return {
        version: gl.getParameter(gl.VERSION),
        renderer: gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER),
        maxTextureSize: gl.getParameter(gl.MAX_TEXTURE_SIZE),
        maxVertexAttribs: gl.getParameter(gl.MAX_VERTEX_ATTRIBS),
    };
}"""

# The page's image as base64 float32 (typed arrays and NaN survive; a JSON array would not);
# the page may hand it over packed so already (``encoding: 'base64-float32-rgb'``)
_RENDER = """async () => {
    const r = await window.sushi.renderLinear();
    const encode = (values) => {
        const bytes = new Uint8Array(Float32Array.from(values).buffer);
        let text = '';
        for (let i = 0; i < bytes.length; i += 0x8000)
            text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
        return btoa(text);
    };
    const packed = r.encoding === 'base64-float32-rgb';  // the page's own packing
    return {width: r.width, height: r.height, data: packed ? r.data : encode(r.data),
            coverage: r.coverage == null ? null : encode(r.coverage)};
}"""

_READY = """async () => {
    try { return {info: await window.sushi.ready}; }
    catch (e) { return {error: String(e && e.message ? e.message : e)}; }
}"""


# One Playwright driver per process, shared by the open sessions (its sync API cannot start a
# second one in the same thread): [driver, number of sessions using it]
_DRIVER: list = [None, 0]


def _driver(sync_playwright):
    if _DRIVER[0] is None:
        _DRIVER[0] = sync_playwright().start()
    _DRIVER[1] += 1
    return _DRIVER[0]


def _release_driver() -> None:
    _DRIVER[1] -= 1
    if _DRIVER[1] == 0:
        _DRIVER[0].stop()
        _DRIVER[0] = None


def chromium_path() -> Path:
    """The Chromium executable: ``$SUSHI_PRT_CHROMIUM`` or ``/usr/bin/chromium``."""
    return Path(os.environ.get("SUSHI_PRT_CHROMIUM", "/usr/bin/chromium"))


def camera_state(camera: Camera) -> dict:
    """A camera as the page's ``setState`` takes it: ``position`` (the camera's origin),
    ``target``, ``up`` (world space, Y up) and ``fov``, the horizontal field of view in degrees
    (Mitsuba's ``fov_axis = "x"``, as :func:`sushi_prt.base.mitsuba_scene.sensor_dict`)."""
    return {
        "position": [float(v) for v in camera.origin],
        "target": [float(v) for v in camera.target],
        "up": [float(v) for v in camera.up],
        "fov": float(camera.fov),
    }


class ViewerSession:
    """The page of ``folder`` (a bake or export folder) open in headless Chromium at
    ``width × height``; use as a context manager, or call :meth:`close`.

    ``info`` is what ``window.sushi.ready`` resolved to, ``webgl`` the WebGL2 context's
    version, renderer and limits, ``problems`` the console errors and warnings and page
    errors so far (``"type: text"``). A :class:`~sushi_prt.base.errors.SetupError` when
    Chromium, Playwright or WebGL2 is missing (saying what to install), a
    :class:`~sushi_prt.base.errors.SushiPrtError` with the page's message when ``ready``
    rejects."""

    def __init__(
        self,
        folder: str | os.PathLike,
        width: int = 640,
        height: int = 400,
        static: str | os.PathLike | None = None,
        timeout_s: float = 120.0,
    ):
        self.problems: list[str] = []
        self._playwright = self._browser = None
        self.server, self.url = serve(folder, static=static)
        try:
            self._open(width, height, timeout_s)
        except BaseException:
            self.close()
            raise

    def _open(self, width: int, height: int, timeout_s: float) -> None:
        try:
            from playwright.sync_api import Error as PlaywrightError
            from playwright.sync_api import sync_playwright
        except ImportError as exc:
            raise SetupError(f"Playwright's Python package is missing: {INSTALL}") from exc
        executable = chromium_path()
        if not executable.is_file():
            raise SetupError(f"no Chromium at {executable}: {INSTALL}")
        self._playwright = _driver(sync_playwright)
        try:
            self._browser = self._playwright.chromium.launch(
                executable_path=str(executable), args=list(CHROMIUM_ARGS)
            )
        except PlaywrightError as exc:
            raise SetupError(f"Chromium ({executable}) does not start: {exc}; {INSTALL}") from exc
        self.page = self._browser.new_page(viewport={"width": int(width), "height": int(height)})
        self.page.set_default_timeout(timeout_s * 1000.0)
        self.page.on("console", self._console)
        self.page.on("pageerror", lambda exc: self.problems.append(f"pageerror: {exc}"))
        self.page.goto(self.url, wait_until="load")
        self.webgl = self.page.evaluate(_WEBGL2)
        if self.webgl is None:
            raise SetupError(
                f"headless Chromium ({executable}) has no WebGL2 context with "
                f"{' '.join(CHROMIUM_ARGS)}: it needs SwiftShader (Debian's chromium package "
                f"ships it) or a GPU; {INSTALL}"
            )
        self._wait_for_contract(timeout_s)
        ready = self.page.evaluate(_READY)
        if "error" in ready:
            raise SushiPrtError(f"the viewer page failed to start: {ready['error']}")
        self.info: dict = ready["info"]

    def _wait_for_contract(self, timeout_s: float) -> None:
        """Wait for ``window.sushi.ready`` to exist; a page whose scripts fail first (an
        uncaught error, a module that does not load) fails at once with its errors."""
        from playwright.sync_api import TimeoutError as PlaywrightTimeout

        waited = 0.0
        while True:
            try:
                self.page.wait_for_function(
                    "() => !!(window.sushi && window.sushi.ready)", timeout=1000.0
                )
                return
            except PlaywrightTimeout:
                waited += 1.0
            if self.problems or waited >= timeout_s:
                raise SushiPrtError(
                    f"the viewer page did not start (no window.sushi.ready after {waited:.0f} s)"
                    + "".join(f"\n  {p}" for p in self.problems)
                )

    def _console(self, message) -> None:
        if message.type in ("error", "warning"):
            self.problems.append(f"{message.type}: {message.text}")

    def set_state(self, state: dict) -> None:
        """``window.sushi.setState(state)`` (awaited when it returns a Promise)."""
        self.page.evaluate("async (state) => { await window.sushi.setState(state); }", state)

    def render_linear(self) -> tuple[np.ndarray, np.ndarray]:
        """One frame: the linear RGB image ``(H, W, 3) float32`` (0 where empty) and its
        coverage ``(H, W) bool``."""
        r = self.page.evaluate(_RENDER)
        width, height = int(r["width"]), int(r["height"])
        data = np.frombuffer(base64.b64decode(r["data"]), dtype=np.float32)
        channels = data.size // max(width * height, 1)
        if data.size != width * height * channels or channels not in (3, 4):
            raise SushiPrtError(
                f"renderLinear gave {data.size} values for {width} × {height} pixels"
            )
        image = data.reshape(height, width, channels)[..., :3].copy()
        covered = np.all(np.isfinite(image), axis=-1)
        if r["coverage"] is not None:
            coverage = np.frombuffer(base64.b64decode(r["coverage"]), dtype=np.float32)
            covered &= coverage.reshape(height, width) > 0.5
        image[~covered] = 0.0
        return image, covered

    def sh_rotation(self, order: int, rotation: np.ndarray) -> np.ndarray:
        """``window.sushi.shRotation``: ``(order², order²)`` float64 of the page's numbers."""
        flat = [float(v) for v in np.asarray(rotation, dtype=np.float64).ravel()]
        values = self.page.evaluate(
            "([order, m]) => Array.from(window.sushi.shRotation(order, m))", [int(order), flat]
        )
        return np.asarray(values, dtype=np.float64).reshape(order * order, order * order)

    def stats(self) -> dict:
        """``window.sushi.stats()``."""
        return self.page.evaluate("() => window.sushi.stats()")

    def close(self) -> None:
        """Close the browser and stop the server."""
        if self._browser is not None:
            self._browser.close()
            self._browser = None
        if self._playwright is not None:
            _release_driver()
            self._playwright = None
        if self.server is not None:
            self.server.shutdown()
            self.server.server_close()
            self.server = None

    def __enter__(self) -> ViewerSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def snapshot(
    folder: str | os.PathLike,
    out_png: str | os.PathLike,
    width: int = 640,
    height: int = 400,
    state: dict | None = None,
    static: str | os.PathLike | None = None,
) -> dict:
    """Render one frame of ``folder``'s runtime scene in headless Chromium with the page's
    ``state`` (module docstring; ``width`` and ``height`` are added to it) and write
    ``out_png`` and the EXR beside it (module docstring). Returns ``{"png", "exr", "width",
    "height", "covered_pixels", "info", "stats", "webgl", "state"}``; a
    :class:`~sushi_prt.base.errors.SushiPrtError` listing them when the page logged errors or
    warnings."""
    out_png = Path(out_png)
    state = dict(state or {}, width=int(width), height=int(height))
    with ViewerSession(folder, width, height, static=static) as session:
        session.set_state(state)
        image, covered = session.render_linear()
        stats = session.stats()
        problems = list(session.problems)
        info, webgl = session.info, session.webgl
    if problems:
        raise SushiPrtError(
            "the viewer page logged errors or warnings:\n  " + "\n  ".join(problems)
        )
    exposure = float(state.get("exposure", 1.0))
    exr = out_png.with_suffix(".exr")
    write_png(out_png, image * exposure)
    write_exr(exr, np.dstack([image, covered.astype(np.float32)]))
    log.info("snapshot %s (%d covered pixels)", out_png, int(covered.sum()))
    return {
        "png": out_png,
        "exr": exr,
        "width": image.shape[1],
        "height": image.shape[0],
        "covered_pixels": int(covered.sum()),
        "info": info,
        "stats": stats,
        "webgl": webgl,
        "state": state,
    }
