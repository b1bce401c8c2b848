"""Scenes: objects (mesh, transform, shader), light groups and a camera; from TOML or Python.

Scene file format (TOML; paths are relative to the scene file)::

    [scene]
    name = "hall"
    mm_per_unit = 1000.0                 # length scale: millimetres per scene unit (default 1)

    [[object]]
    name = "floor"                       # unique
    mesh = "meshes/floor.ply"            # PLY, OBJ, or glTF/GLB (first mesh; its morph
                                         # targets or skin are its animation), or a list of
                                         # per-frame meshes of one topology, drawn as frame 0:
                                         # mesh = ["frame0.ply", "frame1.ply"]
                                         # (BindFrame(n) poses it: sushi_prt.base.animation)
    shader = "shaders/floor.fx"          # a shader with a /*PRT ... */ header
    transform = { translate = [0, 0, 0], rotate_deg = [0, 90, 0], scale = 1.0 }
    # or: transform = { matrix = [[...4 rows of 4...]] } (world_from_object)
    variables = { cFloor = [0.8, 0.7, 0.6] }   # artist-variable overrides (float3 or float)
    textures = { tBase = "textures/floor.png" } # shader texture names -> files (default:
                                         # <name>.exr, then <name>.png beside the scene)
    texel_resolution = [512, 512]        # TexTargets resolution (default 256 x 256)
    unwrap = true                        # no UVs + TexTargets: unwrap with xatlas (false: fail)
    runtime_mesh = "meshes/floor_lo.ply" # simulate on `mesh`, apply to this one (second pass)
    sss_material = "marble"              # SSS(1) receivers: a measured material by name, which
                                         # replaces the header's ScatteringCoef, AbsorptionCoef
                                         # and Refraction (see sushi_prt.base.materials.MATERIALS)
    bc3 = "alternate"                    # TexTargets also written as BC3 (DXT5) DDS by export:
                                         # "none" (default) | "all" | "alternate" (every other
                                         # target of each TexTargets list: 0, 2, 4, ...) |
                                         # ["tName", ...] (sushi_prt.runtime.bc3)
    blend = [[2, 6], [7, 8]]             # blend keys: each a list of the shader's receiver
                                         # indices, summed; the run time LERPs between keys
                                         # by a blend position w in [0, keys - 1] (the talk's
                                         # bind frames / statue scales); indices in no key are
                                         # always summed (sushi_prt.runtime.blend)

    [[object]]
    name = "floor_copy"
    instance_of = "floor"                # an instance: the named object's mesh, shader and
    transform = { rotate_deg = [0, 90, 0] } # transfer, drawn with its own transform; only
                                         # `name` and `transform` may be given with it

    [[light_group]]
    name = "outdoor"
    prt_indices = [0, 1]                 # the PRT material indices this group lights
    window = "dering"                    # none (default) | hann | dering: against SH ringing
    [[light_group.light]]
    type = "directional"                 # directional | sphere | cone | hemisphere | environment
    direction = [0.3, 1.0, 0.2]
    colour = [1.0, 0.95, 0.9]

    [[track]]
    object = "statue"                    # an object (or instance) with blend keys
    times = [0.0, 4.0, 8.0]              # seconds, strictly increasing
    weights = [0.0, 1.0, 0.0]            # blend position at each time, linear in between
    loop = true                          # repeat with period times[-1] - times[0]

    [camera]
    origin = [0, 2, 8]
    target = [0, 1, 0]
    up = [0, 1, 0]
    fov = 40.0                           # degrees, horizontal
    resolution = [640, 400]

Subsurface coefficients are per millimetre (like the published measurements); ``mm_per_unit``
converts scene lengths (D3DX's length scale), so the same material on a model half the size is
twice as translucent.

The world is Y-up. ``rotate_deg`` is applied as X, then Y, then Z rotation (degrees), after
``scale`` and before ``translate``. Errors are :class:`~sushi_prt.base.errors.SceneError` naming the
file, the line of the offending key and the field.

An instance (``instance_of``) is baked once, as its source object: it takes part in no
simulation (it is neither a receiver nor a blocker of any PRT material, so it casts no shadow
in the bake) and stores no transfer; at run time its lighting is carried into the source's frame
(:mod:`sushi_prt.runtime.instancing`). Its transform relative to the source,
``world_from_object(instance) @ inverse(world_from_object(source))``, must be a similarity
(uniform scale times a rotation or reflection, any translation): a non-uniform scale or a shear
is an error, as are an unknown source, an instance of an instance (a chain or a cycle), a source
with no receiver material, and a scale other than 1 on a subsurface (SSS(1)) source. Instances
are kept in :attr:`Scene.instances`, apart from :attr:`Scene.objects`.

Public names: :class:`Scene`, :class:`SceneObject`, :class:`Track`, :class:`LightGroup`,
:class:`Camera`,
:func:`transform_matrix`, :func:`instance_similarity`.
"""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..base.animation import MeshAnimation, frame_list, load_gltf
from ..base.errors import InputError, SceneError
from ..base.mesh import MeshData, load_mesh, transform_points
from ..base.mitsuba_scene import Shape
from .header import ShaderHeader, parse_shader_file, parse_shader_text

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "Camera",
    "LightGroup",
    "Scene",
    "SceneObject",
    "Track",
    "instance_similarity",
    "transform_matrix",
]

_OBJECT_KEYS = (
    "name",
    "mesh",
    "shader",
    "transform",
    "variables",
    "textures",
    "texel_resolution",
    "unwrap",
    "runtime_mesh",
    "sss_material",
    "instance_of",
    "bc3",
    "blend",
)
_INSTANCE_KEYS = ("name", "instance_of", "transform")  # the rest is the source's
INSTANCE_TOLERANCE = 1e-6
"""How far the relative linear map of an instance, divided by its scale, may be from orthogonal
(max |A A^T / s^2 - I|), and its scale from 1 on a subsurface source."""
DEFAULT_TEXEL_RESOLUTION = (256, 256)
_TRANSFORM_KEYS = ("translate", "rotate_deg", "scale", "matrix")
_GROUP_KEYS = ("name", "prt_indices", "window", "light")
WINDOWS = ("none", "hann", "dering")  # per-band windowing of a light group's SH signal
_CAMERA_KEYS = ("origin", "target", "up", "fov", "resolution")
_TOP_KEYS = ("scene", "object", "light_group", "track", "camera")
_TRACK_KEYS = ("object", "times", "weights", "loop")
_SCENE_KEYS = ("name", "mm_per_unit")


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object: its mesh in object space, ``world_from_object (4, 4)`` and its shader."""

    name: str
    mesh: MeshData
    shader: ShaderHeader
    world_from_object: np.ndarray
    variables: dict[str, tuple[float, ...]] = field(default_factory=dict)
    textures: dict[str, str] = field(default_factory=dict)  # shader texture name -> file
    base_dir: str = "."  # where texture names are looked up
    texel_resolution: tuple[int, int] = DEFAULT_TEXEL_RESOLUTION
    unwrap: bool = True
    runtime_mesh: MeshData | None = None  # the second pass resamples results onto it
    sss_material: str | None = None  # overrides the header's subsurface coefficients
    instance_of: str | None = None  # an instance: the source object whose bake it shares
    bc3: str | tuple[str, ...] = "none"  # which TexTargets export also writes as BC3 (DDS)
    animation: MeshAnimation | None = None  # frames BindFrame(n) poses `mesh` at (rest: mesh)
    blend: tuple[tuple[int, ...], ...] = ()  # blend keys: receiver indices summed per key,
    # LERPed between keys at run time (sushi_prt.runtime.blend); indices in no key are summed


@dataclass(frozen=True)
class Track:
    """An animation track of a blended object's blend position ``w`` in [0, keys − 1]:
    ``weights[i]`` at ``times[i]`` (seconds, strictly increasing), linear in between, held
    before the first and after the last time, or repeated with period ``times[-1] − times[0]``
    when ``loop``."""

    object: str
    times: tuple[float, ...]
    weights: tuple[float, ...]
    loop: bool = False

    def position(self, time: float) -> float:
        """The blend position at ``time`` seconds."""
        times = np.asarray(self.times)
        if self.loop and len(times) > 1:
            time = times[0] + (time - times[0]) % (times[-1] - times[0])
        return float(np.interp(time, times, self.weights))


@dataclass(frozen=True)
class LightGroup:
    """Lights summed into one SH signal, applied to the transfer of ``prt_indices``.

    ``lights`` are scene-file tables (see :func:`sushi_prt.config.lights.light_from_dict`);
    ``window`` is applied to the summed signal: ``"hann"`` (per-band Hann weights) or
    ``"dering"`` (the weakest sinc window that keeps the reconstruction non-negative).
    """

    name: str
    prt_indices: tuple[int, ...]
    lights: tuple[dict, ...]
    base_dir: str = "."
    window: str = "none"


@dataclass(frozen=True)
class Camera:
    origin: tuple[float, float, float] = (0.0, 2.0, 8.0)
    target: tuple[float, float, float] = (0.0, 1.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov: float = 40.0
    resolution: tuple[int, int] = (640, 400)


class Scene:
    """A PRT scene: build it with :meth:`add_object` or load a file with :meth:`load`."""

    def __init__(self, name: str = "scene", mm_per_unit: float = 1.0):
        self.name = name
        self.mm_per_unit = _as_length_scale(mm_per_unit)
        self.objects: dict[str, SceneObject] = {}  # simulated objects
        self.instances: dict[str, SceneObject] = {}  # drawn copies of objects (instance_of)
        self.light_groups: list[LightGroup] = []
        self.tracks: dict[str, Track] = {}  # blend-position tracks, by object or instance name
        self.camera: Camera | None = None
        self.file: str | None = None

    # ---- building -------------------------------------------------------------------------
    def add_object(
        self,
        name: str,
        mesh: str | os.PathLike | tuple | list | MeshData | None = None,
        shader: str | os.PathLike | ShaderHeader | None = None,
        transform: np.ndarray | dict | None = None,
        variables: dict | None = None,
        textures: dict | None = None,
        base_dir: str | os.PathLike = ".",
        texel_resolution: int | tuple[int, int] | None = None,
        unwrap: bool = True,
        runtime_mesh: str | os.PathLike | tuple | MeshData | None = None,
        sss_material: str | None = None,
        instance_of: str | None = None,
        bc3: str | list[str] | tuple[str, ...] = "none",
        blend: list | tuple | None = None,
    ) -> SceneObject:
        """Add an object. ``mesh``: a PLY/OBJ/glTF/GLB path, ``(vertices, faces)``,
        :class:`MeshData`, or a list of per-frame meshes (paths or MeshData) of one topology;
        ``shader``: a shader path, header text (``"PrtReceiver0 SHOrder(3)"``) or a parsed
        header; ``transform``: a 4x4 world_from_object matrix or a dict as in scene files;
        ``sss_material``: a measured subsurface material for its SSS(1) receivers;
        ``blend``: blend keys, each a list of the shader's receiver indices (module docstring).

        ``instance_of``: the name of an object already added; the new object is an instance of
        it (module docstring), kept in :attr:`instances`, and takes only ``transform``: every
        other argument is the source's, and giving one is an error."""
        if not isinstance(name, str) or not name:
            raise SceneError(f"object name must be a non-empty string, got {name!r}", field="name")
        if name in self.objects or name in self.instances:
            raise SceneError(f"duplicate object name {name!r}", field="name")
        if instance_of is not None:
            given = {
                "mesh": mesh is not None,
                "shader": shader is not None,
                "variables": bool(variables),
                "textures": bool(textures),
                "texel_resolution": texel_resolution is not None,
                "unwrap": unwrap is not True,
                "runtime_mesh": runtime_mesh is not None,
                "sss_material": sss_material is not None,
                "bc3": bc3 != "none",
                "blend": bool(blend),
            }
            for key, present in given.items():
                if present:
                    raise SceneError(
                        f"object {name!r} is an instance of {instance_of!r} and shares its "
                        f"{key}: give only name, instance_of and transform",
                        field=key,
                    )
            return self._add_instance(name, instance_of, transform)
        for key, value in (("mesh", mesh), ("shader", shader)):
            if value is None:
                raise SceneError(f"object {name!r} has no {key}", field=key)
        mesh, animation = _as_animated_mesh(mesh)
        obj = SceneObject(
            name=name,
            mesh=mesh,
            animation=animation,
            shader=_as_shader(shader),
            world_from_object=transform_matrix(transform),
            variables={k: _as_floats(v, f"variables.{k}") for k, v in (variables or {}).items()},
            textures=_as_texture_map(textures),
            base_dir=str(base_dir),
            texel_resolution=_as_resolution(texel_resolution),
            unwrap=_as_bool(unwrap, "unwrap"),
            runtime_mesh=None if runtime_mesh is None else _as_mesh(runtime_mesh),
            sss_material=_as_sss_material(sss_material),
            bc3=_as_bc3_policy(name, bc3),
        )
        obj = dataclasses.replace(obj, blend=_as_blend(obj, blend))
        for var in obj.variables:
            if var not in obj.shader.variables:
                raise SceneError(
                    f"object {name!r} overrides {var!r}, which its shader does not declare",
                    field=f"variables.{var}",
                    suggestion=_nearest(var, obj.shader.variables),
                )
        _check_bc3_targets(obj)
        self.objects[name] = obj
        return obj

    def _add_instance(self, name: str, instance_of, transform) -> SceneObject:
        if not isinstance(instance_of, str) or not instance_of:
            raise SceneError(
                f"instance_of must be an object name, got {instance_of!r}", field="instance_of"
            )
        if instance_of in self.instances:
            source = self.instances[instance_of].instance_of
            raise SceneError(
                f"object {name!r}: instance_of names {instance_of!r}, which is itself an "
                f"instance (of {source!r}); instances of instances are not allowed, name the "
                f"baked object {source!r}",
                field="instance_of",
            )
        if instance_of not in self.objects:
            raise SceneError(
                f"object {name!r}: instance_of names {instance_of!r}, which is not an object",
                field="instance_of",
                suggestion=_nearest(instance_of, self.objects),
            )
        source = self.objects[instance_of]
        if not source.shader.receivers:
            raise SceneError(
                f"object {name!r}: its source {instance_of!r} has no receiver material, so it "
                "has no transfer to share (instances are not blockers)",
                field="instance_of",
            )
        world = transform_matrix(transform)
        _, scale = instance_similarity(world, source.world_from_object, name)
        if any(m.sss for m in source.shader.receivers) and abs(scale - 1.0) > INSTANCE_TOLERANCE:
            raise SceneError(
                f"object {name!r}: scale {scale:.6g} relative to its subsurface source "
                f"{instance_of!r}; subsurface transfer depends on size, so an SSS(1) source's "
                "instances must keep its scale",
                field="transform",
            )
        obj = dataclasses.replace(
            source, name=name, world_from_object=world, instance_of=instance_of
        )
        self.instances[name] = obj
        return obj

    def lookup(self, name: str) -> SceneObject:
        """The object or instance called ``name`` (KeyError if neither)."""
        if name in self.objects:
            return self.objects[name]
        return self.instances[name]

    def add_light_group(
        self, name: str, prt_indices, lights, base_dir: str = ".", window: str = "none"
    ) -> LightGroup:
        """Add a light group lighting the transfer of ``prt_indices`` (list of light tables)."""
        if window not in WINDOWS:
            raise SceneError(
                f"unknown window {window!r}",
                field="window",
                expected=", ".join(WINDOWS),
                suggestion=_nearest(str(window), WINDOWS),
            )
        group = LightGroup(
            name, tuple(int(i) for i in prt_indices), tuple(lights), base_dir, window
        )
        self.light_groups.append(group)
        return group

    def add_track(self, object: str, times, weights, loop: bool = False) -> Track:
        """Animate the blend position of ``object`` (an object or instance with blend keys):
        ``weights`` (each in [0, keys − 1]) at ``times`` (seconds, strictly increasing)."""
        try:
            obj = self.lookup(object)
        except KeyError:
            raise SceneError(
                f"track names {object!r}, which is not an object or instance",
                field="object",
                suggestion=_nearest(str(object), [*self.objects, *self.instances]),
            ) from None
        if not obj.blend:
            raise SceneError(
                f"track of {object!r}: the object has no blend keys (its `blend` entry)",
                field="object",
            )
        if object in self.tracks:
            raise SceneError(f"a second track for {object!r}", field="object")
        times = _as_floats(times, "times")
        weights = _as_floats(weights, "weights")
        if not times or len(weights) != len(times):
            raise SceneError(
                f"track of {object!r}: {len(times)} times and {len(weights)} weights; give "
                "one weight per time, at least one",
                field="weights",
            )
        if any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise SceneError(f"track of {object!r}: times must increase strictly", field="times")
        last = len(obj.blend) - 1
        bad = [w for w in weights if not 0.0 <= w <= last]
        if bad:
            raise SceneError(
                f"track of {object!r}: blend position {bad[0]} outside [0, {last}] "
                f"({len(obj.blend)} keys)",
                field="weights",
            )
        track = Track(object, times, weights, _as_bool(loop, "loop"))
        self.tracks[object] = track
        return track

    # ---- queries --------------------------------------------------------------------------
    def prt_indices(self) -> tuple[int, ...]:
        """Every PRT material index used by some object, ascending."""
        return tuple(sorted({i for o in self.objects.values() for i in o.shader.indices()}))

    def members(self, index: int) -> tuple[list[SceneObject], list[SceneObject]]:
        """(receivers, blockers) of PRT material ``index``, in scene order."""
        receivers, blockers = [], []
        for obj in self.objects.values():
            for material in obj.shader:
                if material.index == index:
                    (receivers if material.is_receiver else blockers).append(obj)
        return receivers, blockers

    # ---- loading --------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike) -> Scene:
        """Load a TOML scene file (format in the module docstring)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise SceneError(f"cannot read the scene file: {exc.strerror}", file=str(path)) from exc
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            line = getattr(exc, "lineno", None) or _line_from_message(str(exc))
            raise SceneError(f"invalid TOML: {exc}", file=str(path), line=line) from exc
        return _SceneLoader(path, text).build(data)

    @classmethod
    def from_dict(cls, data: dict, base_dir: str | os.PathLike = ".") -> Scene:
        """A scene from a dict with the content of a scene file (format in the module
        docstring: ``{"scene": {...}, "object": [{...}, ...], "light_group": [...],
        "camera": {...}}``), as :meth:`load` builds it from the parsed TOML; relative paths
        (meshes, shaders, textures, environment maps) are relative to ``base_dir``. Errors are
        :class:`SceneError` naming the field (there is no file or line)."""
        if not isinstance(data, dict):
            raise SceneError(f"a scene must be a dict of tables, got {type(data).__name__}")
        return _SceneLoader(None, "", base_dir=Path(base_dir)).build(data)


class _SceneLoader:
    """Turns parsed TOML (or a dict of the same content) into a Scene, adding file and line to
    every error where there is a file."""

    def __init__(self, path: Path | None, text: str, base_dir: Path | None = None):
        self.path = path
        self.base = path.parent if base_dir is None else base_dir
        self.lines = text.splitlines()

    def error(self, message, key=None, section=None, occurrence=0, **extra) -> SceneError:
        line = self._locate(key, section, occurrence) if key else None
        file = None if self.path is None else str(self.path)
        return SceneError(message, file=file, line=line, field=key, **extra)

    def relocate(
        self, exc: SceneError, section: str, occurrence: int, prefix: str = ""
    ) -> SceneError:
        """``exc`` (raised without a file) located in the ``occurrence``-th ``[[section]]``."""
        return self.error(
            prefix + exc.message,
            key=exc.field,
            section=section,
            occurrence=occurrence,
            expected=exc.expected,
            suggestion=exc.suggestion,
        )

    def _locate(self, key: str, section: str | None, occurrence: int) -> int | None:
        """Line (from 1) of ``key = ...`` inside the ``occurrence``-th ``[[section]]`` table."""
        leaf = key.split(".")[-1].split("[")[0]
        seen, inside = -1, section is None
        for number, raw in enumerate(self.lines, 1):
            stripped = raw.strip()
            header = re.match(r"^\[\[?\s*([A-Za-z0-9_.]+)\s*\]\]?", stripped)
            if header:
                if header.group(1) == section:
                    seen += 1
                inside = section is None or (header.group(1) == section and seen == occurrence)
                continue
            if inside and re.match(rf"^(\"?){re.escape(leaf)}\1\s*=", stripped):
                return number
            if inside and re.search(rf"\b{re.escape(leaf)}\s*=", stripped):
                return number
        return None

    def check_keys(self, table: dict, allowed, where: str, section, occurrence) -> None:
        for key in table:
            if key not in allowed:
                raise self.error(
                    f"unknown key in {where}",
                    key=key,
                    section=section,
                    occurrence=occurrence,
                    expected=", ".join(allowed),
                    suggestion=_nearest(key, allowed),
                )

    def build(self, data: dict) -> Scene:
        self.check_keys(data, _TOP_KEYS, "the scene file", None, 0)
        meta = data.get("scene", {})
        self.check_keys(meta, _SCENE_KEYS, "[scene]", "scene", 0)
        try:
            default_name = "scene" if self.path is None else self.path.stem
            scene = Scene(str(meta.get("name", default_name)), meta.get("mm_per_unit", 1.0))
        except SceneError as exc:
            raise self.relocate(exc, "scene", 0) from exc
        scene.file = None if self.path is None else str(self.path)
        objects = data.get("object", [])
        if not isinstance(objects, list) or not objects:
            raise self.error("a scene needs at least one [[object]] table", key="object")
        self._check_instance_sources(objects)
        for i, table in enumerate(objects):  # sources first: an instance may precede its source
            if not (isinstance(table, dict) and "instance_of" in table):
                self._add_object(scene, table, i)
        for i, table in enumerate(objects):
            if isinstance(table, dict) and "instance_of" in table:
                self._add_object(scene, table, i)
        for i, table in enumerate(data.get("light_group", [])):
            self._add_group(scene, table, i)
        for i, table in enumerate(data.get("track", [])):
            self.check_keys(table, _TRACK_KEYS, f"[[track]] #{i + 1}", "track", i)
            try:
                scene.add_track(
                    table.get("object"),
                    table.get("times", []),
                    table.get("weights", []),
                    table.get("loop", False),
                )
            except SceneError as exc:
                raise self.relocate(exc, "track", i) from exc
        if "camera" in data:
            scene.camera = self._camera(data["camera"])
        return scene

    def _add_object(self, scene: Scene, table: dict, i: int) -> None:
        where = f"[[object]] #{i + 1}"
        self.check_keys(table, _OBJECT_KEYS, where, "object", i)
        if "instance_of" in table:
            for key in table:
                if key not in _INSTANCE_KEYS:
                    raise self.error(
                        f"{where} ({table.get('name')!r}) is an instance of "
                        f"{table['instance_of']!r} and shares its {key}: give only "
                        + ", ".join(_INSTANCE_KEYS),
                        key=key,
                        section="object",
                        occurrence=i,
                    )
            try:
                if "name" not in table:
                    raise SceneError(f"{where} has no 'name'", field="instance_of")
                scene.add_object(
                    table["name"],
                    instance_of=table["instance_of"],
                    transform=table.get("transform"),
                )
            except SceneError as exc:
                raise self.relocate(exc, "object", i) from exc
            return
        for key in ("name", "mesh", "shader"):
            if key not in table:
                raise self.error(f"{where} has no {key!r}", key="object", section=None)
        try:
            runtime = table.get("runtime_mesh")
            scene.add_object(
                table["name"],
                mesh=(
                    [self._path(m, "mesh", i) for m in table["mesh"]]
                    if isinstance(table["mesh"], list)
                    else self._path(table["mesh"], "mesh", i)
                ),
                shader=self._path(table["shader"], "shader", i),
                transform=table.get("transform"),
                variables=table.get("variables"),
                textures=table.get("textures"),
                base_dir=self.base,
                texel_resolution=table.get("texel_resolution"),
                unwrap=table.get("unwrap", True),
                runtime_mesh=None if runtime is None else self._path(runtime, "runtime_mesh", i),
                sss_material=table.get("sss_material"),
                bc3=table.get("bc3", "none"),
                blend=table.get("blend"),
            )
        except SceneError as exc:
            if exc.file is not None:
                raise
            raise self.relocate(exc, "object", i) from exc

    def _check_instance_sources(self, objects: list) -> None:
        """Chains and cycles of ``instance_of`` across the file's tables, found before any
        object is built, located at the first instance of one."""
        source_of = {
            t.get("name"): t["instance_of"]
            for t in objects
            if isinstance(t, dict) and "instance_of" in t and isinstance(t["instance_of"], str)
        }
        for i, table in enumerate(objects):
            if not (isinstance(table, dict) and table.get("name") in source_of):
                continue
            path = [table["name"]]
            while path[-1] in source_of and len(path) <= len(source_of):
                path.append(source_of[path[-1]])
                if path[-1] == path[0]:
                    raise self.error(
                        f"object {path[0]!r}: instance_of forms a cycle ({' -> '.join(path)}); "
                        "an instance must name a baked object",
                        key="instance_of",
                        section="object",
                        occurrence=i,
                    )
            if len(path) > 2:
                raise self.error(
                    f"object {path[0]!r}: instance_of names {path[1]!r}, which is itself an "
                    f"instance ({' -> '.join(path)}); instances of instances are not allowed, "
                    f"name the baked object {path[-1]!r}",
                    key="instance_of",
                    section="object",
                    occurrence=i,
                )

    def _path(self, value, key: str, i: int) -> Path:
        if not isinstance(value, str):
            raise self.error("must be a path string", key=key, section="object", occurrence=i)
        path = self.base / value
        if not path.is_file():
            raise self.error(f"file not found: {path}", key=key, section="object", occurrence=i)
        return path

    def _add_group(self, scene: Scene, table: dict, i: int) -> None:
        where = f"[[light_group]] #{i + 1}"
        self.check_keys(table, _GROUP_KEYS, where, "light_group", i)
        name = table.get("name", f"group{i}")
        indices = table.get("prt_indices")
        if not isinstance(indices, list) or not all(isinstance(v, int) and v >= 0 for v in indices):
            raise self.error(
                "must be a list of PRT material indices (integers >= 0)",
                key="prt_indices",
                section="light_group",
                occurrence=i,
            )
        lights = table.get("light", [])
        if not isinstance(lights, list):
            raise self.error("must be an array of tables", key="light", section="light_group")
        from .lights import light_from_dict

        for light in lights:  # validate now, so errors carry file and line
            try:
                light_from_dict(light, order=1, base_dir=str(self.base))
            except SceneError as exc:
                exc.field = exc.field or "type"
                occurrence = sum(len(g.lights) for g in scene.light_groups) + lights.index(light)
                raise self.relocate(exc, "light_group.light", occurrence, f"{where}: ") from exc
        try:
            scene.add_light_group(
                name, indices, lights, base_dir=str(self.base), window=table.get("window", "none")
            )
        except SceneError as exc:
            raise self.relocate(exc, "light_group", i) from exc

    def _camera(self, table: dict) -> Camera:
        self.check_keys(table, _CAMERA_KEYS, "[camera]", "camera", 0)
        try:
            kwargs = {}
            for key in ("origin", "target", "up"):
                if key in table:
                    kwargs[key] = _as_floats(table[key], key, 3)
            if "fov" in table:
                kwargs["fov"] = float(table["fov"])
                if not 0 < kwargs["fov"] < 180:
                    raise SceneError("must lie in (0, 180) degrees", field="fov")
            if "resolution" in table:
                res = table["resolution"]
                if not (
                    isinstance(res, list)
                    and len(res) == 2
                    and all(isinstance(v, int) and v > 0 for v in res)
                ):
                    raise SceneError(
                        "must be [width, height] positive integers", field="resolution"
                    )
                kwargs["resolution"] = tuple(res)
        except (SceneError, TypeError, ValueError) as exc:
            field_name = getattr(exc, "field", None)
            raise self.error(
                str(getattr(exc, "message", exc)), key=field_name or "camera", section="camera"
            ) from exc
        return Camera(**kwargs)


def transform_matrix(transform: np.ndarray | dict | None) -> np.ndarray:
    """A 4x4 world_from_object matrix from None (identity), a matrix or a scene-file table."""
    if transform is None:
        return np.eye(4)
    if isinstance(transform, dict):
        for key in transform:
            if key not in _TRANSFORM_KEYS:
                raise SceneError(
                    "unknown transform key",
                    field=f"transform.{key}",
                    expected=", ".join(_TRANSFORM_KEYS),
                    suggestion=_nearest(key, _TRANSFORM_KEYS),
                )
        if "matrix" in transform:
            if len(transform) > 1:
                raise SceneError(
                    "give either matrix or translate/rotate_deg/scale", field="transform"
                )
            return transform_matrix(np.asarray(transform["matrix"], dtype=np.float64))
        scale = transform.get("scale", 1.0)
        s = np.diag(np.append(np.broadcast_to(_as_floats(scale, "transform.scale", None), 3), 1.0))
        rx, ry, rz = np.radians(_as_floats(transform.get("rotate_deg", [0, 0, 0]), "rotate_deg", 3))
        r = np.eye(4)
        r[:3, :3] = _rot(2, rz) @ _rot(1, ry) @ _rot(0, rx)
        t = np.eye(4)
        t[:3, 3] = _as_floats(transform.get("translate", [0, 0, 0]), "transform.translate", 3)
        matrix = t @ r @ s
    else:
        matrix = np.array(transform, dtype=np.float64)
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise SceneError(
            f"transform must be a finite 4x4 matrix, got shape {matrix.shape}", field="transform"
        )
    if not np.allclose(matrix[3], [0, 0, 0, 1]):
        raise SceneError("transform must be affine (last row 0 0 0 1)", field="transform")
    linear = matrix[:3, :3]
    scale = float(np.prod(np.linalg.norm(linear, axis=0)))
    if scale == 0.0 or abs(np.linalg.det(linear)) < 1e-9 * scale:  # relative: any uniform scale
        raise SceneError("transform is singular", field="transform")
    return matrix


def instance_similarity(
    world_from_instance: np.ndarray, world_from_source: np.ndarray, name: str = "instance"
) -> tuple[np.ndarray, float]:
    """``(Q (3, 3), s)`` with ``A = s Q``, ``A`` the linear part of
    ``world_from_instance @ inverse(world_from_source)``: ``Q`` orthogonal (a rotation, or a
    reflection when ``det A < 0``) and ``s > 0`` the uniform scale. A :class:`SceneError` naming
    ``name`` and the field ``transform`` when ``A`` is not a similarity (non-uniform scale,
    shear) within :data:`INSTANCE_TOLERANCE`."""
    relative = np.asarray(world_from_instance, float) @ np.linalg.inv(world_from_source)
    linear = relative[:3, :3]
    scale = float(abs(np.linalg.det(linear)) ** (1.0 / 3.0))
    q = linear / scale
    error = float(np.max(np.abs(q @ q.T - np.eye(3))))
    if error > INSTANCE_TOLERANCE:
        stretch = np.linalg.svd(linear, compute_uv=False)
        raise SceneError(
            f"object {name!r}: its transform relative to its source is not a rotation or "
            f"reflection times a uniform scale (singular values "
            f"{', '.join(f'{v:.6g}' for v in stretch)}: a non-uniform scale or a shear); an "
            "instance shares the source's transfer, so only uniform scale is allowed",
            field="transform",
        )
    return q, scale


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _as_floats(value, name: str, count: int | None = None) -> tuple[float, ...]:
    values = np.atleast_1d(np.asarray(value, dtype=np.float64)) if _is_numeric(value) else None
    if values is None or values.ndim != 1 or (count is not None and len(values) != count):
        expected = "a number or list of numbers" if count is None else f"{count} numbers"
        raise SceneError(f"expected {expected}, got {value!r}", field=name)
    if not np.all(np.isfinite(values)):
        raise SceneError(f"values must be finite, got {value!r}", field=name)
    return tuple(float(v) for v in values)


def _is_numeric(value) -> bool:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return True
    return isinstance(value, (list, tuple)) and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    )


def _as_texture_map(textures) -> dict[str, str]:
    if textures is None:
        return {}
    if not isinstance(textures, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in textures.items()
    ):
        raise SceneError("must map shader texture names to file paths", field="textures")
    return dict(textures)


def _as_resolution(value) -> tuple[int, int]:
    if value is None:
        return DEFAULT_TEXEL_RESOLUTION
    pair = (value, value) if isinstance(value, int) and not isinstance(value, bool) else value
    if not (
        isinstance(pair, (list, tuple))
        and len(pair) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= 16384 for v in pair)
    ):
        raise SceneError(
            f"must be an integer or [width, height] in 1..16384, got {value!r}",
            field="texel_resolution",
        )
    return (int(pair[0]), int(pair[1]))


def _as_length_scale(value) -> float:
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not number or not np.isfinite(value) or value <= 0:
        raise SceneError(
            f"mm_per_unit must be a finite number > 0 (millimetres per scene unit), got {value!r}",
            field="mm_per_unit",
        )
    return float(value)


def _as_sss_material(value) -> str | None:
    from ..base.materials import MATERIALS

    if value is None:
        return None
    name = str(value).strip().lower()
    if not isinstance(value, str) or name not in MATERIALS:
        raise SceneError(
            f"unknown subsurface material {value!r}",
            field="sss_material",
            expected=", ".join(sorted(MATERIALS)),
            suggestion=_nearest(name, MATERIALS),
        )
    return name


BC3_POLICIES = ("none", "all", "alternate")  # or a list of TexTargets names


def _as_bc3_policy(name: str, value) -> str | tuple[str, ...]:
    """An object's ``bc3`` policy: one of :data:`BC3_POLICIES` or a tuple of target names."""
    if isinstance(value, str) and value in BC3_POLICIES:
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) and v for v in value):
        if len(set(value)) != len(value):
            raise SceneError(
                f"object {name!r}: bc3 names a target twice: {list(value)}", field="bc3"
            )
        return tuple(value)
    raise SceneError(
        f'object {name!r}: bc3 must be "none", "all", "alternate" or a list of TexTargets '
        f"names, got {value!r}",
        field="bc3",
        expected='"none", "all", "alternate", ["tName", ...]',
        suggestion=_nearest(value, BC3_POLICIES) if isinstance(value, str) else None,
    )


def _as_blend(obj: SceneObject, blend) -> tuple[tuple[int, ...], ...]:
    """Blend keys: two or more lists of ``obj``'s receiver indices, no index in two keys."""
    if blend is None:
        return ()
    receivers = [m.index for m in obj.shader.receivers]
    expected = f"a list of two or more lists of receiver indices of {obj.name!r}: {receivers}"
    if not isinstance(blend, (list, tuple)) or len(blend) < 2:
        raise SceneError(
            f"object {obj.name!r}: blend needs two or more keys", field="blend", expected=expected
        )
    keys, seen = [], set()
    for key in blend:
        key = [key] if isinstance(key, int) and not isinstance(key, bool) else key
        if not (
            isinstance(key, (list, tuple))
            and key
            and all(isinstance(i, int) and not isinstance(i, bool) for i in key)
        ):
            raise SceneError(
                f"object {obj.name!r}: blend key {key!r} is not a list of indices",
                field="blend",
                expected=expected,
            )
        for index in key:
            if index not in receivers:
                raise SceneError(
                    f"object {obj.name!r}: blend names PRT index {index}, which is not a "
                    "receiver material of its shader",
                    field="blend",
                    expected=expected,
                )
            if index in seen:
                raise SceneError(
                    f"object {obj.name!r}: PRT index {index} is in two blend keys",
                    field="blend",
                    expected=expected,
                )
            seen.add(index)
        keys.append(tuple(key))
    return tuple(keys)


def _check_bc3_targets(obj: SceneObject) -> None:
    """Every name in a ``bc3`` list must be one of the object's receivers' ``TexTargets``."""
    if isinstance(obj.bc3, str):
        return
    targets = [t for m in obj.shader.receivers for t in m.tex_targets]
    for target in obj.bc3:
        if target not in targets:
            raise SceneError(
                f"object {obj.name!r}: bc3 names {target!r}, which is not one of its TexTargets"
                + (f" ({', '.join(targets)})" if targets else " (it has none)"),
                field="bc3",
                suggestion=_nearest(target, targets),
            )


def _as_bool(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise SceneError(f"must be true or false, got {value!r}", field=name)
    return value


def _as_animated_mesh(mesh) -> tuple[MeshData, MeshAnimation | None]:
    """The rest mesh and its animation: a glTF/GLB file's, or a list of per-frame meshes."""
    if isinstance(mesh, list):
        if not mesh:
            raise SceneError("a mesh list needs at least one mesh", field="mesh")
        meshes = [_as_mesh(m) for m in mesh]
        animation = frame_list(meshes, ", ".join(m.source for m in meshes))
        return animation.rest, animation
    if isinstance(mesh, (str, os.PathLike)) and Path(mesh).suffix.lower() in (".gltf", ".glb"):
        return load_gltf(mesh)
    return _as_mesh(mesh), None


def _as_mesh(mesh) -> MeshData:
    if isinstance(mesh, MeshData):
        return mesh
    if isinstance(mesh, (str, os.PathLike)):
        return load_mesh(mesh)
    if isinstance(mesh, tuple) and len(mesh) == 2:
        return MeshData.from_arrays(*mesh)
    raise InputError(f"mesh must be a path, (vertices, faces) or MeshData, got {type(mesh)}")


def _as_shader(shader) -> ShaderHeader:
    """A parsed header from a ShaderHeader, a shader path, or header text."""
    if isinstance(shader, ShaderHeader):
        return shader
    if isinstance(shader, os.PathLike):
        return parse_shader_file(shader)
    if isinstance(shader, str):
        looks_like_path = "\n" not in shader and not shader.lstrip().lower().startswith(
            ("prt", "/*")
        )
        if looks_like_path or (
            len(shader) < 4096 and "\n" not in shader and Path(shader).is_file()
        ):
            return parse_shader_file(shader)  # a missing file is a HeaderError naming it
        return parse_shader_text(shader)
    raise InputError(f"shader must be a path, header text or ShaderHeader, got {type(shader)}")


def _nearest(word: str, options) -> str | None:
    matches = difflib.get_close_matches(word, list(options), n=1)
    return matches[0] if matches else None


def _line_from_message(message: str) -> int | None:
    match = re.search(r"line (\d+)", message)
    return int(match.group(1)) if match else None


def world_shape(obj: SceneObject) -> Shape:
    """The object's mesh in world space; a mirroring transform (det < 0) reverses the faces'
    winding, so front faces stay front faces (bounces only gather from the front)."""
    faces = obj.mesh.faces
    if np.linalg.det(obj.world_from_object[:3, :3]) < 0:
        faces = faces[:, ::-1]
    return Shape(obj.name, transform_points(obj.world_from_object, obj.mesh.vertices), faces)
