"""The viewer: the runtime scene relit live in a browser, and headless snapshots of it.

Takes an export folder (``scene.glb`` with the ``SUSHI_prt`` extension and its texel targets,
written by :func:`sushi_prt.runtime.export.export`) or a bake folder holding one in ``export/``;
gives a local HTTP server of the WebGL page (:mod:`~.server`: ``/`` the page, ``/static/`` its
modules in ``sushi_prt/viewer/static/``, ``/scene/`` the export folder) and one-frame renders of
that page in headless Chromium driven by Playwright (:mod:`~.snapshot`: a PNG tone-mapped as
relight's preview, the linear image as EXR). The page computes what
:func:`sushi_prt.runtime.relight.relight` computes, L·T per vertex and per texel, with the
same controls (lighting rotation, light-group scales, blend positions, time), so every viewer
state has a Python counterpart.

Public names: :func:`~.server.serve`, :func:`~.server.export_folder`,
:func:`~.snapshot.snapshot`, :class:`~.snapshot.ViewerSession`.
"""
